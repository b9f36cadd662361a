"""The error-state EKF as a library, on synthetic flights with known truth.

The synthetic truth is integrated with the filter's own discrete model, so with the
filter's noise settings equal to the synthetic sensors' the errors must be consistent
with the covariance (NEES, NIS). Tolerances are stated at each assertion.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from foldquad_core.airframe import formation_angles, load_airframe
from foldquad_core.geometry import cog_offset_m
from foldquad_core.messages import ImuSample, MocapPose, SensorFrame
from firmware_model.estimation.ekf import ErrorStateEkf
from firmware_model.estimation.lever_arm import CogModel, cog_specific_force
from firmware_model.estimation.params import EkfParams, load_ekf_params
from firmware_model.estimation.quaternion import conjugate, log_quaternion, multiply
from firmware_model.estimation.synthetic import SyntheticSensors, fly, gc_position, replay

AF = load_airframe()
S = SyntheticSensors()


def params(**over) -> EkfParams:
    """The filter's noises equal to the synthetic sensors' (so NEES/NIS can be checked)."""
    base = dict(gyro_noise_rad_s=S.gyro_noise_rad_s, accel_noise_m_s2=S.accel_noise_m_s2,
                ev_pos_noise_m=S.mocap_pos_noise_m, ev_att_noise_rad=S.mocap_att_noise_rad,
                ev_delay_ms=S.mocap_latency_ms, gps_pos_noise_m=S.gps_pos_noise_m,
                gps_vel_noise_m_s=S.gps_vel_noise_m_s, gps_delay_ms=S.gps_latency_ms,
                baro_noise_m=S.baro_noise_m, mag_noise_gauss=S.mag_noise_gauss)
    base.update(over)
    return EkfParams(**base)


def make(aiding=("mocap",), **over) -> ErrorStateEkf:
    return ErrorStateEkf(params(**over), AF, aiding=aiding, initial_position_ned_m=(0.0, 0.0, -2.0))


@pytest.fixture(scope="module")
def flight60():
    return fly(60.0, np.random.default_rng(11))


def test_nees_and_nis_consistent_with_mocap(flight60):
    ekf = make()
    r = replay(ekf, flight60)
    nees = r.nees[1000:]                      # after 10 s (biases learned)
    # 15 states: a consistent filter averages 15. Samples are correlated over ~1 s, so the
    # mean of 5000 carries maybe 50 independent values: a band of ±40 % is ~3 σ of chi²(15·50)/50.
    assert 0.6 * 15 <= float(np.nanmean(nees)) <= 1.4 * 15
    # NIS per degree of freedom of the motion-capture fusion: 1 when consistent (6 dof per sample,
    # 6000 samples, nearly independent: ±5 %).
    nis = ekf.health["mocap"].summary()["nis_per_dof"]
    assert 0.95 <= nis <= 1.05
    # the present estimate (output predictor) within 3 mm RMS of the truth per axis
    err = r.estimate_position_ned_m[100:] - gc_position(flight60)[100:]
    assert np.all(np.sqrt(np.mean(err ** 2, axis=0)) < 0.003)


def test_biases_converge(flight60):
    ekf = make()
    replay(ekf, flight60)
    # 60 s of wander with mocap at 100 Hz: gyro bias to 0.5 mrad/s, accelerometer bias to
    # 0.01 m/s² (the covariance's own 1σ after 60 s is ~0.1 mrad/s and ~2 mm/s²).
    assert np.all(np.abs(ekf.bg - flight60.bias_gyro) < 5e-4)
    assert np.all(np.abs(ekf.ba - flight60.bias_accel) < 0.01)
    # and the filter says how well it knows them: error within 4 of its σ
    sd = np.sqrt(np.diag(ekf.P))
    assert np.all(np.abs(ekf.bg - flight60.bias_gyro) < 4 * sd[9:12])
    assert np.all(np.abs(ekf.ba - flight60.bias_accel) < 4 * sd[12:15])


def test_gps_aiding_consistent_and_converges():
    fl = fly(60.0, np.random.default_rng(12))
    ekf = make(aiding=("gps", "baro", "mag"))
    r = replay(ekf, fl, aiding=("gps", "baro", "mag"))
    nis = ekf.health["gps"].summary()["nis_per_dof"]
    # GPS at 10 Hz: 600 fixes × 6 dof; ±15 % (the 110 ms delay and the output predictor on top)
    assert 0.85 <= nis <= 1.15, nis
    err = r.estimate_position_ned_m[1000:] - gc_position(fl)[1000:]
    rms = np.sqrt(np.mean(err ** 2, axis=0))
    # 0.3 m GPS noise at 10 Hz smoothed by the IMU: under 0.2 m RMS per axis
    assert np.all(rms < 0.2), rms


def test_delayed_fusion_equals_fusion_without_delay():
    """Mocap 30 ms late with EKF2_EV_DELAY = 30 ms against the same mocap on time with no delay."""
    lat = 30.0
    late = fly(30.0, np.random.default_rng(13), dataclasses.replace(S, mocap_latency_ms=lat))
    ontime = fly(30.0, np.random.default_rng(13), dataclasses.replace(S, mocap_latency_ms=0.0))
    truth = gc_position(ontime)[300:]
    e_ok = replay(make(ev_delay_ms=lat), late).estimate_position_ned_m[300:] - truth
    e_ref = replay(make(ev_delay_ms=0.0), ontime).estimate_position_ned_m[300:] - truth
    e_naive = replay(make(ev_delay_ms=0.0), late).estimate_position_ned_m[300:] - truth
    rms = lambda e: float(np.sqrt(np.mean(e ** 2)))  # noqa: E731
    # same draws: the delayed horizon + output predictor (tau 0.1 / 0.05 s) track the no-delay filter
    # within 0.5 mm RMS (measured 0.21 mm; with EKF2's 0.25 s time constants 1.2 mm)
    assert float(np.sqrt(np.mean((e_ok - e_ref) ** 2))) < 5e-4
    # the 30 ms of prediction on top cost a little: within 1.5x of the on-time filter (measured
    # 0.32 against 0.24 mm), both sub-millimetre
    assert rms(e_ok) < 1.5 * rms(e_ref) and rms(e_ok) < 1e-3
    # fusing the late samples as if on time is clearly worse (3x at least at ~0.5 m/s)
    assert rms(e_naive) > 3.0 * rms(e_ok)


def test_cog_model_equals_geometry():
    m = CogModel(AF)
    for th in np.random.default_rng(3).uniform(0.0, 0.5 * math.pi, (20, 4)):
        assert np.max(np.abs(m.offset_m(th) - cog_offset_m(th, AF))) < 1e-12   # a linear fit of an exact form


def test_cog_specific_force_against_finite_differences():
    """f_imu = f_CoG − (α×r + ω×(ω×r) + 2ω×ṙ + r̈): position of the IMU point differentiated twice."""
    from firmware_model.estimation.quaternion import exp_rotvec, rotation
    r_of = lambda t: np.array((0.01 * math.sin(t), 0.004 * t * t, -0.002 * t))  # noqa: E731
    w_of = lambda t: np.array((0.5 * math.sin(2 * t), 0.3, -0.2 * t))  # noqa: E731
    # attitude by fine integration; the CoG at rest at the origin (f_CoG = −Rᵀ g)
    dt, n = 1e-4, 12001
    q = np.array((1.0, 0.0, 0.0, 0.0))
    pts = []
    for k in range(n):
        t = k * dt
        pts.append(-rotation(q) @ r_of(t))            # p_imu = p_CoG − R r
        q = multiply(q, exp_rotvec(w_of(t + 0.5 * dt) * dt))
        q /= np.linalg.norm(q)
    k = 6000
    t = k * dt
    a_imu = (pts[k + 1] - 2 * pts[k] + pts[k - 1]) / dt ** 2
    qk = np.array((1.0, 0.0, 0.0, 0.0))
    for j in range(k):
        qk = multiply(qk, exp_rotvec(w_of((j + 0.5) * dt) * dt))
        qk /= np.linalg.norm(qk)
    R = rotation(qk)
    g = np.array((0.0, 0.0, 9.80665))
    f_imu = R.T @ (a_imu - g)
    f_cog = R.T @ (-g)
    h = 1e-5
    r, r_dot = r_of(t), (r_of(t + h) - r_of(t - h)) / (2 * h)
    r_ddot = (r_of(t + h) - 2 * r_of(t) + r_of(t - h)) / h ** 2
    alpha = (w_of(t + h) - w_of(t - h)) / (2 * h)
    got = cog_specific_force(f_imu, w_of(t), alpha, r, r_dot, r_ddot)
    # the terms are ~1e-2 m/s²; finite differences at 0.1 ms leave < 2e-4 m/s²
    assert np.max(np.abs(got - f_cog)) < 2e-4
    assert np.max(np.abs(f_imu - f_cog)) > 5e-3          # the terms are really there


def test_lever_arm_through_a_formation_change():
    """Dead-reckon 3 s through X → T (the CoG moves 7 mm back): the lever arm keeps the GC estimate."""
    model = CogModel(AF)
    x, tform = formation_angles(AF, "X"), formation_angles(AF, "T")

    def arms(t):
        s = min(max((t - 10.0) / 3.0, 0.0), 1.0)
        s = s * s * (3 - 2 * s)                                   # the formation manager's smoothstep
        return x + s * (tform - x)

    # a near-perfect IMU (no bias, 1e-4 noise) isolates the lever-arm term from the IMU's own drift
    quiet = dataclasses.replace(S, accel_noise_m_s2=1e-4, gyro_noise_rad_s=1e-5, gyro_bias_rad_s=(0.0, 0.0, 0.0),
                                accel_bias_m_s2=(0.0, 0.0, 0.0))
    fl = fly(14.0, np.random.default_rng(14), quiet,
             motion=0.5, arms_of_time=arms, cog_of=model.offset_m)
    assert abs(fl.cog_m[-1, 0] - fl.cog_m[0, 0]) > 0.006                  # the CoG really moved

    def run(lever: bool):
        ekf = make(accel_noise_m_s2=0.001, gyro_noise_rad_s=1e-4, gyro_bias_init_rad_s=1e-4,
                   accel_bias_init_m_s2=1e-3)
        if not lever:
            # an EKF that integrates the CoG but takes the IMU's specific force for the CoG's
            ekf.lever.correct = lambda f_imu, omega: f_imu
        cut = {k for k in range(1000, 1400)}                  # no mocap from 10 s: dead reckoning
        fl2 = dataclasses.replace(fl, mocap=[m for m in fl.mocap if int(round(m[1] / 1e4)) not in cut
                                             and m[1] < 10_000_000])
        r = replay(ekf, fl2)
        return r.estimate_position_ned_m[1300] - gc_position(fl)[1300]

    e_with, e_without = run(True), run(False)
    # with the lever arm: the 3 s of dead reckoning drift < 1.5 mm (the finite differences of the gyro
    # and of c(θ) at 100 Hz);
    # without it the CoG is integrated with the GC's acceleration, and the GC estimate is off by
    # the CoG's 7 mm shift
    assert np.linalg.norm(e_with) < 1.5e-3, e_with
    assert np.linalg.norm(e_without) > 5e-3, e_without


def _rotated_90_z(v):
    return np.array((-v[1], v[0], v[2]))


@pytest.mark.parametrize("fault", ["gyro_wrong", "gyro_garbage", "accel_garbage", "mag_wrong", "mag_garbage"])
def test_sensor_fault_detected_and_left_out(fault):
    fl = fly(20.0, np.random.default_rng(15))
    rng = np.random.default_rng(99)
    k0 = 1000                                                # fault at 10 s
    sensor = fault.split("_")[0]

    def faults(k, gyro, accel, mag):
        # mag: the (arrival, time, field) sample of this tick or None; return a field to replace it
        if k < k0:
            return gyro, accel, None
        if fault == "gyro_wrong":
            return _rotated_90_z(gyro), accel, None
        if fault == "gyro_garbage":
            return rng.uniform(-34.9, 34.9, 3), accel, None
        if fault == "accel_garbage":
            return gyro, rng.uniform(-156.9, 156.9, 3), None
        if fault == "mag_wrong":
            return gyro, accel, None if mag is None else _rotated_90_z(mag[2])
        return gyro, accel, None if mag is None else rng.uniform(-4.0, 4.0, 3)

    events = []
    ekf = ErrorStateEkf(params(), AF, aiding=("mocap", "mag"), initial_position_ned_m=(0, 0, -2),
                        on_event=lambda s, kind, t, why: events.append((s, kind, t, why)))
    replay(ekf, fl, aiding=("mocap", "mag"), faults=faults)
    lost = [e for e in events if e[1] == "distrusted"]
    # exactly the faulty sensor, once, within 3 s of the fault (the bound)
    assert [e[0] for e in lost] == [sensor], events
    assert lost[0][2] - 10_000_000 <= 3_000_000
    assert not ekf.health[sensor].trusted


@pytest.mark.parametrize("aiding", [("mocap", "mag"), ("gps", "baro", "mag")])
@pytest.mark.parametrize("n_bad, distrusted", [(1, False), (3, False), (4, True), (20, True)])
def test_gyro_glitch_against_a_broken_gyro(aiding, n_bad, distrusted):
    # GIVEN a hover whose gyro reads +-3 rad/s off, alternating, for n_bad samples at 10 s (each refused as a
    # jump, and so is the jump back), with motion capture or with GPS (no window check: one pass per window
    # stands in for it, so that the first refusal is not the gyro's only outcome)
    fl = fly(20.0, np.random.default_rng(15))
    events = []
    ekf = ErrorStateEkf(params(), AF, aiding=aiding, initial_position_ned_m=(0, 0, -2),
                        on_event=lambda s, kind, t, why: events.append((s, kind, t)))

    def faults(k, gyro, accel, mag):
        return (gyro + 3.0 * (-1) ** k if 1000 <= k < 1000 + n_bad else gyro), accel, None

    replay(ekf, fl, aiding=aiding, faults=faults)
    lost = [e for e in events if e[0] == "gyro" and e[1] == "distrusted"]
    # THEN up to 4 refusals in a row (3 bad samples and the jump back) are a glitch (trusted throughout);
    # the 5th refusal in a row distrusts it at once (GYRO_REFUSALS_DISTRUST): the 4th bad sample's way back,
    # or the 5th bad sample
    assert ekf.health["gyro"].refused >= n_bad
    if distrusted:
        assert lost and lost[0][2] == int(fl.time_us[1004]), events
    else:
        assert lost == [] and ekf.health["gyro"].trusted, events


def test_accel_garbage_with_thrust_model_keeps_position():
    """An accelerometer reading garbage in a hover is refused sample by sample against the motor thrusts."""
    fl = fly(20.0, np.random.default_rng(16), motion=0.0)
    rng = np.random.default_rng(5)
    ekf = make()
    thrust = np.full(4, AF.mass_kg * 9.80665 / 4)
    from foldquad_core.messages import ImuSample as Imu
    mocap = list(fl.mocap)
    worst = 0.0
    for k in range(fl.time_us.size):
        t = int(fl.time_us[k])
        while mocap and mocap[0][0] <= t:
            m = mocap.pop(0)
            ekf.update_mocap(m[0], m[2], m[3])
        acc = fl.accel[k] if k < 1000 else rng.uniform(-156.9, 156.9, 3)
        ekf.predict(Imu(t, acc, fl.gyro[k], 1013.25, 0.0), fl.arm_angles_rad[k], thrust)
        if k > 1000:
            worst = max(worst, float(np.max(np.abs(ekf.estimate().position_ned_m - fl.position_ned_m[k]))))
    assert not ekf.health["accel"].trusted
    # flown on the thrust model instead: the GC estimate stays within 5 mm of the truth
    assert worst < 5e-3, worst  # noqa


def test_healthy_sensors_never_rejected_over_a_long_hover():
    fl = fly(300.0, np.random.default_rng(17), motion=0.3)
    events = []
    ekf = ErrorStateEkf(params(), AF, aiding=("mocap", "baro", "mag"), initial_position_ned_m=(0, 0, -2),
                        on_event=lambda *e: events.append(e))
    replay(ekf, fl, aiding=("mocap", "baro", "mag"))
    assert events == []
    # 5-SD gates on Gaussian innovations: P(reject) ~ 1e-6 per axis; 30 000 mocap samples × 6
    # axes, 6000 baro/mag samples: no more than 2 rejections in all
    assert sum(h.rejected for h in ekf.health.values()) <= 2
    assert all(h.trusted for h in ekf.health.values())


def test_nan_and_out_of_range_refused_counted_never_fused():
    ekf = make(aiding=("mocap", "gps", "baro", "mag"))
    fl = fly(2.0, np.random.default_rng(18), motion=0.0)
    replay(ekf, fl, aiding=("mocap",))
    P0, p0, q0 = ekf.P.copy(), ekf.p.copy(), ekf.q.copy()
    queued = [len(q) for q in ekf._queues.values()]
    t = int(fl.time_us[-1])
    bad = [
        ("mocap", lambda: ekf.update_mocap(t, (math.nan, 0, 0), (1, 0, 0, 0))),
        ("mocap", lambda: ekf.update_mocap(t, (0, 0, -2), (2.0, 0, 0, 0))),        # not a unit quaternion
        ("mocap", lambda: ekf.update_mocap(t, (1e6, 0, 0), (1, 0, 0, 0))),
        ("gps", lambda: ekf.update_gps(t, (0, 0, math.inf), (0, 0, 0))),
        ("gps", lambda: ekf.update_gps(t, (0, 0, 0), (500.0, 0, 0))),
        ("baro", lambda: ekf.update_baro(t, math.nan)),
        ("baro", lambda: ekf.update_baro(t, 1e6)),
        ("mag", lambda: ekf.update_mag(t, (math.nan, 0, 0))),
        ("mag", lambda: ekf.update_mag(t, (10.0, 0, 0))),
    ]
    for sensor, call in bad:
        before = ekf.health[sensor].refused
        assert call() is False
        assert ekf.health[sensor].refused == before + 1
    # nothing queued, nothing fused: the state and covariance are untouched
    assert all(len(q) == n for q, n in zip(ekf._queues.values(), queued))
    assert np.array_equal(ekf.P, P0) and np.array_equal(ekf.p, p0) and np.array_equal(ekf.q, q0)
    # a NaN IMU sample: refused and counted, the last good one held, the estimate stays finite
    g0 = ekf.health["gyro"].refused
    ekf.predict(ImuSample(t + 10_000, np.array((0, 0, -9.8)), np.array((math.nan, 0, 0)), 1013.0, 0.0),
                fl.arm_angles_rad[-1])
    assert ekf.health["gyro"].refused == g0 + 1 and ekf.stats["imu_held"] == 1
    assert np.all(np.isfinite(ekf.estimate().position_ned_m))


def test_sensor_frame_entry_point_matches_the_low_level_calls():
    fl = fly(3.0, np.random.default_rng(19), motion=0.5)
    a, b = make(), make()
    replay(a, fl)
    mocap = list(fl.mocap)
    for k in range(fl.time_us.size):
        t = int(fl.time_us[k])
        poses = []
        while mocap and mocap[0][0] <= t:
            m = mocap.pop(0)
            poses.append(MocapPose(m[1], m[2], m[3], None, None, received_us=m[0]))
        b.update_frame(SensorFrame(t, ImuSample(t, fl.accel[k], fl.gyro[k], 1013.25, 0.0), None, None,
                                   mocap=tuple(poses), arm_angles_rad=fl.arm_angles_rad[k]))
    assert np.array_equal(a.estimate().position_ned_m, b.estimate().position_ned_m)


def test_config_file_loads_and_bad_value_named():
    p = load_ekf_params()
    assert p.ev_delay_ms >= 0.0
    from foldquad_core.config import ConfigError
    with pytest.raises(ConfigError, match="EKF|ev_pos_noise_m"):
        import tempfile, pathlib  # noqa: E401
        d = pathlib.Path(tempfile.mkdtemp()) / "bad.yaml"
        d.write_text("ekf:\n  ev_pos_noise_m: -1\n")
        load_ekf_params(d)


def test_attitude_from_mocap_quaternion_error_small(flight60):
    ekf = make()
    r = replay(ekf, flight60)
    errs = [np.linalg.norm(log_quaternion(multiply(conjugate(qt), qe)))
            for qt, qe in zip(flight60.quaternion_wxyz[100:], r.estimate_quaternion_wxyz[100:])]
    # 2 mrad mocap noise at 100 Hz fused with a 2 mrad/s gyro: RMS attitude error < 0.1°
    assert math.degrees(float(np.sqrt(np.mean(np.square(errs))))) < 0.1


@pytest.mark.parametrize("fallback", [0, 1])
def test_can_hold_estimate_is_the_status_validity_without_the_snapshot(fallback):
    # GIVEN a 20 s mocap-aided hover whose gyro turns to garbage at 10 s (it is then distrusted),
    # with the gyro's fallback (FQ_GYR_FB) off and on
    fl = fly(20.0, np.random.default_rng(15))
    rng = np.random.default_rng(99)
    ekf = make(gyro_fallback=fallback)
    seen: list[bool] = []

    def check_then_fault(k, gyro, accel, mag):
        # WHEN asked at every tick (before the tick's measurements), as the controller asks
        st = ekf.status()
        # THEN can_hold_estimate is status()'s position_valid and attitude_valid
        assert ekf.can_hold_estimate() is (st.position_valid and st.attitude_valid), k
        seen.append(ekf.can_hold_estimate())
        return (gyro if k < 1000 else rng.uniform(-34.9, 34.9, 3)), accel, None

    replay(ekf, fl, faults=check_then_fault)
    # both answers were asked for: not before the first fusion, yes in the hover; once the gyro is out,
    # no without the fallback, yes with it (the motion capture's rates hold the attitude)
    assert seen[0] is False and any(seen[1:1000]) and seen[-1] is bool(fallback)
    assert not ekf.health["gyro"].trusted and ekf.gyro_fallback_active is bool(fallback)
