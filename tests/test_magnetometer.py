"""The SITL's magnetometer: earth field at home in the body frame, bias, noise, own stream."""

from __future__ import annotations

import math

import numpy as np
import pytest

from foldquad_core.config import ConfigError, Section
from foldquad_core.hil import codec as hc
from foldquad_sitl.hil_sensors import MagnetometerConfig, MagnetometerModel, body_field_gauss
from foldquad_sitl.imu_model import ImuConfig, ImuModel

FIELD = (0.2131, 0.0112, 0.4299)


def _yaw_q(yaw_rad: float) -> tuple[float, float, float, float]:
    return (math.cos(0.5 * yaw_rad), 0.0, 0.0, math.sin(0.5 * yaw_rad))


def test_body_field_level_and_yawed_by_hand():
    # GIVEN level attitude, yaw 0: body axes = NED axes, so B_b = B_n
    assert body_field_gauss(FIELD, (1.0, 0.0, 0.0, 0.0)) == pytest.approx(FIELD, abs=1e-15)
    # WHEN the nose points east (yaw +90 deg) THEN body x (forward) sees the east component,
    # body y (right = south) sees minus north; down unchanged
    assert body_field_gauss(FIELD, _yaw_q(math.pi / 2)) == pytest.approx((0.0112, -0.2131, 0.4299), abs=1e-12)
    # rolled 180 deg about x: y and z flip
    assert body_field_gauss(FIELD, (0.0, 1.0, 0.0, 0.0)) == pytest.approx((0.2131, -0.0112, -0.4299), abs=1e-12)


def test_body_field_matches_the_codec_rotation_for_random_attitudes():
    rng = np.random.default_rng(3)
    for _ in range(200):
        q = rng.standard_normal(4)
        q /= np.linalg.norm(q)
        got = body_field_gauss(FIELD, tuple(q.tolist()))
        ref = hc.rotate_world_to_body(q, FIELD)
        # 1e-12: both are exact rotations in double precision
        assert got == pytest.approx(ref, abs=1e-12)
        # the magnitude is the earth's field, whatever the attitude
        assert math.sqrt(sum(g * g for g in got)) == pytest.approx(math.sqrt(sum(f * f for f in FIELD)), rel=1e-12)


def test_noise_and_bias_have_the_configured_sigma():
    cfg = MagnetometerConfig(FIELD, noise_gauss=0.002, bias_gauss=0.005)
    biases = np.array([MagnetometerModel(cfg, np.random.default_rng(s)).bias_gauss for s in range(2000)])
    # 2000 x 3 draws: the sample sigma is within 4 % of 0.005 at ~4 standard errors (1.6 %)
    assert biases.std() == pytest.approx(0.005, rel=0.04)
    m = MagnetometerModel(cfg, np.random.default_rng(11))
    r = np.array([m.measure((1.0, 0.0, 0.0, 0.0)) for _ in range(5000)])
    # the mean is field + this run's bias (fixed), to 3 sigma/sqrt(5000) = 8.5e-5 G
    assert r.mean(axis=0) == pytest.approx(np.array(FIELD) + m.bias_gauss, abs=1e-4)
    # white noise sigma 0.002 G to 4 % (15000 draws: standard error 0.6 %)
    assert (r - r.mean(axis=0)).std() == pytest.approx(0.002, rel=0.04)


def test_noise_free_magnetometer_reads_field_plus_bias_without_drawing():
    rng = np.random.default_rng(5)
    m = MagnetometerModel(MagnetometerConfig(FIELD, noise_gauss=0.0, bias_gauss=0.0), rng)
    state = rng.bit_generator.state
    assert m.measure((1.0, 0.0, 0.0, 0.0)) == FIELD
    assert rng.bit_generator.state == state


def test_magnetometer_stream_leaves_the_imu_stream_alone():
    # GIVEN the SITL's seeding (foldquad_sitl.sensor_suite): IMU from [seed, 6], magnetometer from [seed, 2]
    alone = ImuModel(ImuConfig(), 100, np.random.default_rng([7, 6]))
    with_mag = ImuModel(ImuConfig(), 100, np.random.default_rng([7, 6]))
    mag = MagnetometerModel(MagnetometerConfig(), np.random.default_rng([7, 2]))
    for _ in range(50):
        a = alone.measure((0.0, 0.0, -9.8), (0.0, 0.0, 0.0))
        mag.measure((1.0, 0.0, 0.0, 0.0))
        b = with_mag.measure((0.0, 0.0, -9.8), (0.0, 0.0, 0.0))
        # THEN the IMU readings are bit-identical with and without the magnetometer drawing
        assert a == b


@pytest.mark.parametrize("data, key", [
    ({"earth_field_ned_gauss": [0.2, 0.0]}, "earth_field_ned_gauss"),
    ({"earth_field_ned_gauss": [0.0, 0.0, 0.01]}, "earth_field_ned_gauss"),
    ({"earth_field_ned_gauss": [0.2, 0.0, 9.0]}, "earth_field_ned_gauss[2]"),
    ({"noise_gauss": -0.1}, "noise_gauss"),
    ({"bias_gauss": "x"}, "bias_gauss"),
    ({"noise": 0.1}, "noise"),
])
def test_magnetometer_config_errors_name_the_key(data, key):
    with pytest.raises(ConfigError) as e:
        MagnetometerConfig.from_section(Section(data, "sitl.yaml", "sitl.magnetometer"))
    assert key in str(e.value)


def test_sitl_hil_sensor_carries_the_magnetometer():
    # GIVEN the SITL server of configs/sitl.yaml on the ground, level, yaw 0
    from tests.test_fast_paths import _sitl_server
    s = _sitl_server(seed=2)
    sensor = [m for m in s._tick_messages(0) if type(m).id == hc.mavlink2.MAVLINK_MSG_ID_HIL_SENSOR][0]
    # THEN every field group is flagged and the field is the configured one (+ bias, noise)
    assert sensor.fields_updated == hc.FIELDS_ACCEL | hc.FIELDS_GYRO | hc.FIELDS_MAG | hc.FIELDS_BARO == 0x1BFF
    expected = np.array(s.config.magnetometer.earth_field_ned_gauss)
    # 0.03 G: 0.005 G bias and 0.002 G noise at over 5 sigma
    assert np.array([sensor.xmag, sensor.ymag, sensor.zmag]) == pytest.approx(expected, abs=0.03)
