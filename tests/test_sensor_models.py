"""The SITL's sensor models: noise statistics against their configuration, bias behaviour,
and configuration errors that name the key (foldquad_sitl.imu_model, baro_model, gps_model,
mocap_model, noise_processes, sensor_suite)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from foldquad_core.config import ConfigError, Section
from foldquad_core.geo import HomePosition, global_to_ned
from foldquad_sitl.baro_model import BaroConfig, BaroModel
from foldquad_sitl.gps_model import GpsConfig, GpsModel
from foldquad_sitl.imu_model import ImuConfig, ImuModel
from foldquad_sitl.mocap_model import MocapConfig, MocapModel
from foldquad_sitl.noise_processes import (GM_ALLAN_PEAK, gauss_markov_allan_variance,
                                           gauss_markov_sigma_for_instability)
from foldquad_sitl.sensor_suite import load_sensor_suite_config

RATE_HZ = 100
HOME = HomePosition(47.397742, 8.545594, 488.0)
QUIET = dict(gyro_bias_instability_rad_s=0.0, accel_bias_instability_m_s2=0.0, gyro_turn_on_bias_rad_s=0.0,
             accel_turn_on_bias_m_s2=0.0)


def allan_deviation(x: np.ndarray, rate_hz: float, averaging_time_s: float) -> float:
    """Overlapping Allan deviation of a rate signal (the test's own reference implementation)."""
    m = int(round(averaging_time_s * rate_hz))
    c = np.concatenate(([0.0], np.cumsum(x))) / rate_hz   # integrated signal
    tau = m / rate_hz
    d = c[2 * m:] - 2.0 * c[m:-m] + c[:-2 * m]
    return float(np.sqrt(np.mean(d * d) / (2.0 * tau * tau)))


def _imu_series(cfg: ImuConfig, n: int, seed: int = 1) -> tuple[np.ndarray, np.ndarray, ImuModel]:
    m = ImuModel(cfg, RATE_HZ, np.random.default_rng(seed))
    r = [m.measure((0.0, 0.0, -9.81), (0.0, 0.0, 0.0)) for _ in range(n)]
    return np.array([a for a, _ in r]), np.array([g for _, g in r]), m


def test_white_noise_sigma_is_the_density_times_root_rate():
    # GIVEN the BMI088 densities with drift and turn-on bias off
    cfg = ImuConfig(**QUIET)
    acc, gyr, _ = _imu_series(cfg, 20_000)
    # THEN σ per sample = N √f: 2.44e-4 × 10 = 2.44e-3 rad/s, 1.57e-3 × 10 = 0.0157 m/s²
    # (60 000 samples per sensor: the sample σ's standard error is 0.3 %; 3 % tolerance)
    assert gyr.std() == pytest.approx(cfg.gyro_noise_density_rad_s_sqrt_hz * math.sqrt(RATE_HZ), rel=0.03)
    assert (acc - acc.mean(axis=0)).std() == pytest.approx(cfg.accel_noise_density_m_s2_sqrt_hz * math.sqrt(RATE_HZ),
                                                           rel=0.03)
    # AND the white noise's Allan deviation is N/√T (angle random walk) at 0.1 s and 1 s
    # (200 s of data: at T = 1 s ~200 independent pairs per axis, ±5 %; 10 % tolerance)
    for t in (0.1, 1.0):
        got = np.mean([allan_deviation(gyr[:, i], RATE_HZ, t) for i in range(3)])
        assert got == pytest.approx(cfg.gyro_noise_density_rad_s_sqrt_hz / math.sqrt(t), rel=0.10), t


def test_gauss_markov_allan_peak_is_the_data_sheet_bias_instability():
    # GIVEN a gyro with only the bias drift, τ = 1 s (short, so that 3000 s hold ~800 peaks)
    b = 9.7e-6   # the BMI088's 2 °/h
    cfg = ImuConfig(gyro_noise_density_rad_s_sqrt_hz=0.0, accel_noise_density_m_s2_sqrt_hz=0.0,
                    gyro_bias_instability_rad_s=b, gyro_turn_on_bias_rad_s=0.0, accel_turn_on_bias_m_s2=0.0,
                    bias_correlation_time_s=1.0)
    _, gyr, _ = _imu_series(cfg, 300_000, seed=3)
    sigma = gauss_markov_sigma_for_instability(b)
    # THEN the drift is stationary with σ = B / 0.617 (300 000 samples correlated over 100:
    # ~3000 independent per axis, standard error of σ ~1.3 %; 5 % tolerance)
    assert GM_ALLAN_PEAK == pytest.approx(0.6174, abs=1e-3)   # the closed form's maximum
    assert gyr.std() == pytest.approx(sigma, rel=0.05)
    # AND its Allan deviation follows the closed form, peaking at B near T = 1.89 τ
    # (at T = 1.89 s ~1500 averages per axis: ±3 %; 8 % tolerance)
    for t in (0.5, 1.89, 5.0):
        got = np.mean([allan_deviation(gyr[:, i], RATE_HZ, t) for i in range(3)])
        assert got == pytest.approx(math.sqrt(gauss_markov_allan_variance(t, sigma, 1.0)), rel=0.08), t
    peak = np.mean([allan_deviation(gyr[:, i], RATE_HZ, 1.89) for i in range(3)])
    assert peak == pytest.approx(b, rel=0.08)


def test_turn_on_bias_is_constant_within_a_run_and_has_the_configured_sigma():
    # GIVEN no white noise and no drift: a reading is truth + the turn-on bias, exactly
    cfg = ImuConfig(gyro_noise_density_rad_s_sqrt_hz=0.0, accel_noise_density_m_s2_sqrt_hz=0.0,
                    gyro_bias_instability_rad_s=0.0, accel_bias_instability_m_s2=0.0)
    acc, gyr, m = _imu_series(cfg, 500)
    # THEN every sample of the run carries the same bias (bit-identical: no draw reaches it)
    assert np.all(gyr == np.array(m.gyro_turn_on_bias_rad_s))
    assert np.all(acc == np.array((0.0, 0.0, -9.81)) + np.array(m.accel_turn_on_bias_m_s2))
    # AND across 2000 runs (seeds) it has the configured 1-σ per axis (6000 draws: ±0.9 %; 4 %)
    biases = np.array([ImuModel(cfg, RATE_HZ, np.random.default_rng(s)).gyro_turn_on_bias_rad_s for s in range(2000)])
    assert biases.std() == pytest.approx(cfg.gyro_turn_on_bias_rad_s, rel=0.04)
    # AND the same seed gives the same bias (a run repeats exactly)
    again = ImuModel(cfg, RATE_HZ, np.random.default_rng(1))
    assert again.gyro_turn_on_bias_rad_s == m.gyro_turn_on_bias_rad_s


def test_readings_clip_at_the_full_scale():
    m = ImuModel(ImuConfig(**QUIET), RATE_HZ, np.random.default_rng(0))
    acc, gyr = m.measure((500.0, -500.0, 0.0), (50.0, -50.0, 0.0))
    assert acc[:2] == (235.4, -235.4) and gyr[:2] == (34.9, -34.9)


def test_barometer_noise_drift_and_offset():
    cfg = BaroConfig(noise_hpa=0.012, drift_hpa=0.0, turn_on_offset_hpa=1.5)
    m = BaroModel(cfg, RATE_HZ, np.random.default_rng(4))
    p = np.array([m.measure(1000.0)[0] for _ in range(20_000)])
    # white noise alone: σ 0.012 hPa (standard error 0.5 %; 3 %), mean = the run's offset (±8.5e-5 hPa at 1 σ)
    assert p.std() == pytest.approx(0.012, rel=0.03)
    assert p.mean() - 1000.0 == pytest.approx(m.turn_on_offset_hpa, abs=5e-4)
    # the drift alone: stationary σ 0.06 hPa (τ = 1 s here: 200 000 samples ~ 2000 independent, ±1.6 %; 6 %)
    d = BaroModel(BaroConfig(noise_hpa=0.0, drift_hpa=0.06, drift_correlation_time_s=1.0, turn_on_offset_hpa=0.0),
                  RATE_HZ, np.random.default_rng(5))
    q = np.array([d.measure(1000.0)[0] for _ in range(200_000)])
    assert q.std() == pytest.approx(0.06, rel=0.06)
    # and the altitude is the ISA altitude of the noisy pressure: −8.3 m per hPa near sea level
    p0, a0, _ = d.measure(1013.25)
    assert a0 == pytest.approx(-(p0 - 1013.25) * 8.43, abs=0.05)


def test_gps_white_noise_and_drift_statistics():
    # GIVEN the receiver without drift: the fix scatters with the white noise only
    cfg = GpsConfig(horizontal_drift_m=0.0, vertical_drift_m=0.0)
    m = GpsModel(cfg, HOME, np.random.default_rng(6))
    truth_p, truth_v = (1.0, -2.0, -3.0), (0.5, 0.0, -0.2)
    fixes = [m.measure(0, truth_p, truth_v) for _ in range(20_000)]
    p = np.array([f.position_ned_m for f in fixes])
    v = np.array([f.velocity_ned_m_s for f in fixes])
    # σ 0.1 / 0.1 / 0.2 m and 0.05 / 0.05 / 0.1 m/s (standard error 0.5 %; 3 %)
    assert p.std(axis=0) == pytest.approx([0.1, 0.1, 0.2], rel=0.03)
    assert v.std(axis=0) == pytest.approx([0.05, 0.05, 0.1], rel=0.03)
    # AND lat/lon/alt are the same position (through the geo conversion: 1 µm round trip)
    f = fixes[0]
    assert global_to_ned(f.lat_deg, f.lon_deg, f.alt_m, HOME) == pytest.approx(f.position_ned_m, abs=1e-6)
    # AND the reported accuracy is the configured total 1-σ
    assert f.eph_m == pytest.approx(0.1) and f.epv_m == pytest.approx(0.2)
    # GIVEN the drift alone (τ = 1 s, 10 Hz: 50 000 fixes ~ 5000 independent, ±1 %; 5 %)
    d = GpsModel(GpsConfig(horizontal_noise_m=0.0, vertical_noise_m=0.0, drift_correlation_time_s=1.0), HOME,
                 np.random.default_rng(7))
    e = np.array([d.measure(0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)).position_ned_m for _ in range(50_000)])
    assert e.std(axis=0) == pytest.approx([1.27, 1.27, 2.5], rel=0.05)
    # AND consecutive fixes are correlated as e^(−0.1 s / 1 s) = 0.905 (±0.01)
    assert np.corrcoef(e[1:, 0], e[:-1, 0])[0, 1] == pytest.approx(math.exp(-0.1), abs=0.01)


def test_mocap_noise_is_millimetres_and_a_tenth_of_a_degree():
    cfg = MocapConfig()
    m = MocapModel(cfg, np.random.default_rng(8))
    q_true = (math.cos(0.3), 0.0, 0.0, math.sin(0.3))
    poses = [m.measure(0, (1.0, 2.0, -1.5), q_true) for _ in range(20_000)]
    p = np.array([r.position_ned_m for r in poses])
    assert p.std(axis=0) == pytest.approx([0.001] * 3, rel=0.03)
    # attitude error: the rotation angle between true and measured; with three axes of
    # σ 0.00175 rad its mean square is 3σ² (±1 %; 3 %)
    ang = np.array([2.0 * math.acos(min(1.0, abs(sum(a * b for a, b in zip(r.quaternion_wxyz, q_true)))))
                    for r in poses])
    assert math.sqrt(np.mean(ang ** 2)) == pytest.approx(math.sqrt(3) * 0.00175, rel=0.03)


def _sitl(**sections) -> Section:
    return Section(sections, "configs/sitl.yaml", "sitl")


@pytest.mark.parametrize("sections, key, fragment", [
    ({"gps": {"rate_hz": 7}}, "sitl.gps.rate_hz", "must divide the HIL rate"),
    ({"gps": {"rate_hz": 10.0}}, "sitl.gps.rate_hz", "expected an integer"),
    ({"gps": {"latency_ms": 115.0}}, "sitl.gps.latency_ms", "whole number of HIL ticks"),
    ({"gps": {"latency_ms": -10.0}}, "sitl.gps.latency_ms", ""),
    ({"mocap": {"rate_hz": 300}}, "sitl.mocap.rate_hz", "must divide the HIL rate"),
    ({"mocap": {"latency_ms": 2.5}}, "sitl.mocap.latency_ms", "whole number of HIL ticks"),
    ({"mocap": {"position_noise_m": "1 mm"}}, "sitl.mocap.position_noise_m", ""),
    ({"imu": {"gyro_noise_density_rad_s_sqrt_hz": -1e-4}}, "sitl.imu.gyro_noise_density_rad_s_sqrt_hz", ""),
    ({"imu": {"bias_correlation_time_s": 0.0}}, "sitl.imu.bias_correlation_time_s", ""),
    ({"imu": {"accel_range_m_s2": 20.0}}, "sitl.imu.accel_range_m_s2", ""),
    ({"imu": {"gyro_noise": 1e-4}}, "sitl.imu.gyro_noise", "unknown key"),
    ({"baro": {"noise_hpa": float("nan")}}, "sitl.baro.noise_hpa", ""),
    ({"baro": {"drift_correlation_time_s": -1.0}}, "sitl.baro.drift_correlation_time_s", ""),
])
def test_bad_sensor_config_is_one_line_naming_file_key_and_value(sections, key, fragment):
    with pytest.raises(ConfigError) as e:
        load_sensor_suite_config(_sitl(**sections), 100)
    text = str(e.value)
    assert "configs/sitl.yaml" in text and key in text and fragment in text and "\n" not in text


def test_the_shipped_config_loads_and_its_latencies_are_whole_ticks():
    from foldquad_core.hil.link_config import SITL_CONFIG_FILE, load_link_config
    from foldquad_sitl.sitl_process import load_sitl_config
    link, root = load_link_config(SITL_CONFIG_FILE)
    cfg = load_sitl_config(root, link).sensors
    assert cfg.imu.part == "Bosch BMI088" and cfg.gps.rate_hz == 10 and cfg.mocap.rate_hz == 100
    assert (cfg.gps.latency_ms, cfg.mocap.latency_ms) == (110.0, 10.0)
    # the old 'sensors' section is gone: a file that still has it is told so, naming the key
    with pytest.raises(ConfigError, match=r"sitl\.sensors"):
        load_sitl_config(Section({"sitl": {**root.data["sitl"], "sensors": {}}}, "x.yaml"), link)


@pytest.mark.parametrize("kind,size", [("normal", 12), ("normal", 3), ("uniform", 2)])
def test_draw_block_gives_the_per_sample_draws_in_order(kind, size):
    # GIVEN two generators of the same seed, one drawn per sample, one through a block of 5 samples
    from foldquad_sitl.noise_processes import DrawBlock
    per_sample, blocked = np.random.default_rng([7, 6]), np.random.default_rng([7, 6])
    draw = per_sample.standard_normal if kind == "normal" else per_sample.random
    block = DrawBlock(blocked, size, kind, samples=5)
    # WHEN 23 samples are taken (four blocks and part of a fifth)
    # THEN every sample is the same floats, bit for bit (a model's readings do not change)
    for n in range(23):
        assert block.take() == draw(size).tolist(), n
    # AND the blocked generator has drawn exactly the five blocks: 25 samples' worth
    draw(2 * size)
    assert blocked.random() == per_sample.random()
    with pytest.raises(ValueError, match="kind"):
        DrawBlock(blocked, 2, "gauss")
    with pytest.raises(ValueError, match="size and samples"):
        DrawBlock(blocked, 0)
