"""Synthetic flights for the EKF: a known trajectory, its IMU and aiding measurements.

The truth is integrated with the filter's own discrete model (each IMU sample's rates
and specific force held over the period that ends at its time stamp), so with matching noise settings the filter's errors must be
consistent with its covariance (the NEES/NIS tests). Used by ``tests/test_estimation_ekf.py``
and ``foldquad bench estimator``; every draw comes from the ``numpy.random.Generator``
passed in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from foldquad_core.constants import GRAVITY_M_S2
from firmware_model.estimation.quaternion import conjugate, exp_rotvec, log_quaternion, multiply, rotation

_G = np.array((0.0, 0.0, GRAVITY_M_S2))


@dataclass(frozen=True)
class SyntheticSensors:
    """Noise (1 σ) and latencies of the synthetic sensors."""

    gyro_noise_rad_s: float = 0.002
    accel_noise_m_s2: float = 0.02
    gyro_bias_rad_s: tuple = (0.01, -0.008, 0.005)
    accel_bias_m_s2: tuple = (0.1, -0.08, 0.12)
    mocap_pos_noise_m: float = 0.001
    mocap_att_noise_rad: float = 0.002
    mocap_rate_hz: int = 100
    mocap_latency_ms: float = 10.0
    gps_pos_noise_m: float = 0.3
    gps_vel_noise_m_s: float = 0.1
    gps_rate_hz: int = 10
    gps_latency_ms: float = 110.0
    baro_noise_m: float = 0.1
    baro_offset_m: float = 3.0
    mag_noise_gauss: float = 0.005
    earth_field_ned_gauss: tuple = (0.2131, 0.0112, 0.4299)


@dataclass
class SyntheticFlight:
    """Per IMU tick k (rate ``1/dt_s``): the truth and what each sensor delivered.

    Attributes
    ----------
    time_us : ndarray (N,)
    position_ned_m, velocity_ned_m_s : ndarray (N, 3)
        CoG truth (= GC: the synthetic airframe keeps c = 0 unless ``cog_m`` says otherwise).
    quaternion_wxyz : ndarray (N, 4)
    gyro, accel : ndarray (N, 3)
        Measured (bias + noise).
    arm_angles_rad : ndarray (N, 4)
    mocap, gps, baro, mag : list of (arrival_time_us, sample_time_us, values...)
    """

    dt_s: float
    time_us: np.ndarray
    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    quaternion_wxyz: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    arm_angles_rad: np.ndarray
    mocap: list = field(default_factory=list)
    gps: list = field(default_factory=list)
    baro: list = field(default_factory=list)
    mag: list = field(default_factory=list)
    bias_gyro: np.ndarray = field(default_factory=lambda: np.zeros(3))
    bias_accel: np.ndarray = field(default_factory=lambda: np.zeros(3))
    cog_m: np.ndarray | None = None            # (N, 3) c(θ) when the lever arm is simulated


def fly(duration_s: float, rng: np.random.Generator, sensors: SyntheticSensors = SyntheticSensors(),
        dt_s: float = 0.01, motion: float = 1.0, arm_angles_rad=(0.7853981633974483,) * 4,
        start_ned_m=(0.0, 0.0, -2.0), arms_of_time=None, cog_of=None) -> SyntheticFlight:
    """A hover with a smooth wander (``motion`` scales it; 0 = still) and its measurements.

    The vehicle circles ±0.5 m · motion horizontally, bobs ±0.2 m · motion, and rolls /
    pitches / yaws with rates up to ~0.3 rad/s · motion; the arms stay at ``arm_angles_rad``
    unless ``arms_of_time(t)`` gives them. With ``cog_of(θ)`` (the CoG from the GC, body FRD)
    the truth is the CoG, the IMU sits at the GC and reads the lever-arm terms (r = c(θ),
    ṙ and r̈ by central differences of c(θ(t)) over 1 ms, α analytic), and motion capture
    measures the GC (p − R c).
    """
    n = int(round(duration_s / dt_s))
    t = np.arange(n) * dt_s
    s = sensors
    p = np.empty((n, 3))
    v = np.empty((n, 3))
    q = np.empty((n, 4))
    w_true = np.empty((n, 3))
    f_true = np.empty((n, 3))
    imu_f = np.empty((n, 3))
    cogs = np.zeros((n, 3))
    pk = np.asarray(start_ned_m, dtype=float).copy()
    vk = np.zeros(3)
    qk = np.array((1.0, 0.0, 0.0, 0.0))
    for k in range(n):
        # sample k holds the rates and specific force over (t[k-1], t[k]] (PX4's convention: the
        # IMU's delta angle / delta velocity up to its time stamp); the truth at k is after them
        tk = t[k]
        wk = motion * np.array((0.3 * math.sin(0.9 * tk), 0.25 * math.sin(0.7 * tk + 1.0), 0.2 * math.sin(0.3 * tk)))
        # a target acceleration that keeps the vehicle near its start (a spring on the wander)
        a_des = motion * np.array((-0.5 * 0.36 * math.sin(0.6 * tk), -0.5 * 0.25 * math.cos(0.5 * tk),
                                   -0.2 * 0.64 * math.sin(0.8 * tk)))
        R = rotation(qk)
        fk = R.T @ (a_des - _G)
        w_true[k], f_true[k] = wk, fk
        if cog_of is not None:
            h = 1e-3
            c0, cm, cp = (np.asarray(cog_of(arms_of_time(tt)), float) for tt in (tk, tk - h, tk + h))
            r_dot = (cp - cm) / (2 * h)
            r_ddot = (cp - 2 * c0 + cm) / (h * h)
            alpha = motion * np.array((0.27 * math.cos(0.9 * tk), 0.175 * math.cos(0.7 * tk + 1.0),
                                       0.06 * math.cos(0.3 * tk)))
            imu_f[k] = fk - (np.cross(alpha, c0) + np.cross(wk, np.cross(wk, c0)) + 2 * np.cross(wk, r_dot) + r_ddot)
            cogs[k] = c0
        if k > 0:
            acc = R @ fk + _G
            pk = pk + vk * dt_s + 0.5 * dt_s * dt_s * acc
            vk = vk + acc * dt_s
            qn = multiply(qk, exp_rotvec(wk * dt_s))
            qk = qn / np.linalg.norm(qn)
        p[k], v[k], q[k] = pk, vk, qk
    gyro = w_true + np.asarray(s.gyro_bias_rad_s) + s.gyro_noise_rad_s * rng.standard_normal((n, 3))
    if cog_of is None:
        imu_f = f_true
    accel = imu_f + np.asarray(s.accel_bias_m_s2) + s.accel_noise_m_s2 * rng.standard_normal((n, 3))
    t_us = np.round(t * 1e6).astype(np.int64)
    arms = (np.tile(np.asarray(arm_angles_rad, float), (n, 1)) if arms_of_time is None
            else np.array([arms_of_time(tt) for tt in t], dtype=float))
    flight = SyntheticFlight(dt_s, t_us, p, v, q, gyro, accel, arms,
                             bias_gyro=np.asarray(s.gyro_bias_rad_s, float), bias_accel=np.asarray(s.accel_bias_m_s2, float), cog_m=cogs)
    B = np.asarray(s.earth_field_ned_gauss)
    mocap_every = max(1, int(round(1.0 / (s.mocap_rate_hz * dt_s))))
    gps_every = max(1, int(round(1.0 / (s.gps_rate_hz * dt_s))))
    lat_m = int(round(s.mocap_latency_ms * 1000))
    lat_g = int(round(s.gps_latency_ms * 1000))
    for k in range(n):
        if k % mocap_every == 0:
            dq = exp_rotvec(s.mocap_att_noise_rad * rng.standard_normal(3))
            qm = multiply(q[k], dq)
            gc = p[k] - rotation(q[k]) @ cogs[k]
            flight.mocap.append((int(t_us[k]) + lat_m, int(t_us[k]),
                                 gc + s.mocap_pos_noise_m * rng.standard_normal(3), qm))
        if k % gps_every == 0:
            flight.gps.append((int(t_us[k]) + lat_g, int(t_us[k]),
                               p[k] + s.gps_pos_noise_m * rng.standard_normal(3),
                               v[k] + s.gps_vel_noise_m_s * rng.standard_normal(3)))
        if k % 5 == 0:
            flight.baro.append((int(t_us[k]), int(t_us[k]), -p[k][2] + s.baro_offset_m
                                + s.baro_noise_m * rng.standard_normal()))
            flight.mag.append((int(t_us[k]), int(t_us[k]),
                               rotation(q[k]).T @ B + s.mag_noise_gauss * rng.standard_normal(3)))
    return flight




@dataclass
class Replay:
    """What :func:`replay` recorded per tick."""

    estimate_position_ned_m: np.ndarray       # the output (present), GC
    estimate_quaternion_wxyz: np.ndarray
    horizon_index: np.ndarray                 # tick index of the filter's time (−1 before it starts)
    horizon_error: np.ndarray                 # (N, 15) error of the delayed filter's state vs truth
    horizon_variance: np.ndarray              # (N, 15) diag(P)
    nees: np.ndarray                          # (N,) full 15-state NEES at the horizon (NaN before)
    update_us: np.ndarray                     # wall time of one tick's calls, µs


def replay(ekf, flight: SyntheticFlight, aiding=("mocap",), faults=None, timed: bool = False) -> Replay:
    """Feed ``flight`` to ``ekf`` tick by tick (measurements that arrived by then, then the IMU).

    ``faults(k, gyro, accel, mag)`` may return altered (gyro, accel, mag) for tick k.
    """
    import time as _time
    from foldquad_core.messages import ImuSample

    n = flight.time_us.size
    est_p = np.full((n, 3), np.nan)
    est_q = np.full((n, 4), np.nan)
    h_idx = np.full(n, -1)
    h_err = np.full((n, 15), np.nan)
    h_var = np.full((n, 15), np.nan)
    nees = np.full(n, np.nan)
    upd = np.zeros(n)
    queues = {name: list(getattr(flight, name)) for name in aiding}
    mag_by_k = {}
    if "mag" in aiding:
        mag_by_k = {i * 5: m for i, m in enumerate(flight.mag)}
    dt_us = int(round(flight.dt_s * 1e6))
    for k in range(n):
        t_k = int(flight.time_us[k])
        gyro, accel = flight.gyro[k], flight.accel[k]
        mag_override = None
        if faults is not None:
            gyro, accel, mag_override = faults(k, gyro, accel, mag_by_k.get(k))
        t0 = _time.perf_counter() if timed else 0.0
        for name, qu in queues.items():
            while qu and qu[0][0] <= t_k:
                item = qu.pop(0)
                if name == "mocap":
                    ekf.update_mocap(item[0], item[2], item[3])
                elif name == "gps":
                    ekf.update_gps(item[0], item[2], item[3])
                elif name == "baro":
                    ekf.update_baro(item[0], item[2])
                elif name == "mag":
                    m = mag_override if (mag_override is not None and item[1] == t_k) else item[2]
                    ekf.update_mag(item[0], m)
        ekf.predict(ImuSample(t_k, accel, gyro, 1013.25, 0.0), flight.arm_angles_rad[k])
        est = ekf.estimate()
        if timed:
            upd[k] = (_time.perf_counter() - t0) * 1e6
        est_p[k] = est.position_ned_m
        est_q[k] = est.quaternion_wxyz
        if ekf.time_us is not None:
            j = int(round(ekf.time_us / dt_us))
            h_idx[k] = j
            if 0 <= j < n:
                e = np.empty(15)
                e[0:3] = ekf.p - flight.position_ned_m[j]
                e[3:6] = ekf.v - flight.velocity_ned_m_s[j]
                e[6:9] = log_quaternion(multiply(conjugate(flight.quaternion_wxyz[j]), ekf.q))
                # bias truth (constant) — the synthetic IMU's bias
                e[9:12] = ekf.bg - flight.bias_gyro
                e[12:15] = ekf.ba - flight.bias_accel
                h_err[k] = e
                d = np.diag(ekf.P).copy()
                h_var[k] = d
                try:
                    nees[k] = float(e @ np.linalg.solve(ekf.P, e))
                except np.linalg.LinAlgError:
                    nees[k] = np.nan
    return Replay(est_p, est_q, h_idx, h_err, h_var, nees, upd)





def gc_position(flight: SyntheticFlight) -> np.ndarray:
    """The geometric centre's true position per tick (p − R c; = p without a lever arm)."""
    if flight.cog_m is None or not np.any(flight.cog_m):
        return flight.position_ned_m
    return np.array([p - rotation(q) @ c for p, q, c in zip(flight.position_ned_m, flight.quaternion_wxyz,
                                                             flight.cog_m)])
__all__ = ["Replay", "SyntheticFlight", "SyntheticSensors", "fly", "gc_position", "replay"]
