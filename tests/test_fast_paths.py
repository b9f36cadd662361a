"""The hot-path versions of plant and link functions equal their readable references.

Each fast path (fused RK4, scalar geometry, scalar mixer, direct payload packing) is
checked against the function it replaces, on random inputs: bit-identical where the
floating-point operations are the same, else within a stated rounding tolerance.
"""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from foldquad_sitl.rigid_body import RigidBodyParams, rk4_step, rk4_step_reference


def _random_state(rng: random.Random) -> tuple[float, ...]:
    q = [rng.gauss(0.0, 1.0) for _ in range(4)]
    n = math.sqrt(sum(v * v for v in q))
    return tuple([rng.uniform(-5.0, 5.0) for _ in range(6)] + [v / n for v in q]
                 + [rng.uniform(-5.0, 5.0) for _ in range(3)])


def test_fused_rk4_is_bit_identical_to_the_reference():
    # GIVEN a full (non-diagonal) inertia, drag and wind, random states and inputs
    rng = random.Random(7)
    p = RigidBodyParams(1.0, (0.0042, 1e-5, 2e-5, 1e-5, 0.0043, 3e-5, 2e-5, 3e-5, 0.0078),
                        (238.0, -0.5, -0.6, -0.5, 232.0, -0.9, -0.6, -0.9, 128.0), 0.01,
                        (1.0, -0.5, 0.2), 9.81)
    for _ in range(2000):
        s = _random_state(rng)
        args = (s, 0.001, rng.uniform(0.0, 20.0), rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1),
                rng.uniform(-0.1, 0.1), p)
        # THEN the fused step does the same float operations: exactly equal, no tolerance
        assert rk4_step(*args) == rk4_step_reference(*args)


@pytest.fixture(scope="module")
def airframe():
    from foldquad_core.airframe import load_airframe
    return load_airframe()


def _angle_samples(airframe, n: int = 300) -> list[np.ndarray]:
    rng = np.random.default_rng(3)
    return ([np.asarray(f.arm_angles_rad, dtype=float) for f in airframe.formations]
            + [rng.uniform(airframe.servo_min_rad, airframe.servo_max_rad, 4) for _ in range(n)])


@pytest.mark.parametrize("motor_height_m", [0.0, 0.02])
def test_scalar_geometry_snapshot_equals_the_reference_functions(airframe, motor_height_m):
    import dataclasses
    from foldquad_core.geometry import (GeometryConstants, allocation_matrix, cog_offset_m,
                                        formation_residuals_kgm2, geometry_snapshot_scalar, inertia_blended_kgm2)
    airframe = dataclasses.replace(airframe, motor_height_m=motor_height_m)
    res = formation_residuals_kgm2(airframe)
    k = GeometryConstants.from_airframe(airframe, res)
    for th in _angle_samples(airframe):
        cog, alloc, inertia = cog_offset_m(th, airframe), allocation_matrix(th, airframe), \
            inertia_blended_kgm2(th, airframe)
        c2, m2, i2 = geometry_snapshot_scalar(th.tolist(), k)
        # the same model with the arithmetic in another order: a few ulp of the largest
        # entry (1e-15 relative)
        np.testing.assert_allclose(c2, cog, rtol=0, atol=1e-15 * max(1.0, np.max(np.abs(cog))))
        np.testing.assert_allclose(np.reshape(m2, (4, 4)), alloc, rtol=0, atol=1e-15 * np.max(np.abs(alloc)))
        np.testing.assert_allclose(np.reshape(i2, (3, 3)), inertia, rtol=0, atol=1e-15 * np.max(np.abs(inertia)))
    # at a formation the table inertia is reproduced (the blend weight branch)
    f = airframe.formations[-1]
    _, _, i_f = geometry_snapshot_scalar(list(f.arm_angles_rad), k)
    np.testing.assert_allclose(np.diag(np.reshape(i_f, (3, 3))), f.inertia_table_kgm2, rtol=1e-12)


def test_closed_form_inverses_equal_numpy(airframe):
    from foldquad_core.geometry import allocation_matrix, inertia_blended_kgm2
    from foldquad_core.small_linalg import inverse_3x3, inverse_4x4
    for th in _angle_samples(airframe):
        m = allocation_matrix(th, airframe)
        i = inertia_blended_kgm2(th, airframe)
        ref4, ref3 = np.linalg.inv(m), np.linalg.inv(i)
        # cond(M) ~ 60, cond(I) < 10: cofactors lose < 100 ulp of the largest entry
        np.testing.assert_allclose(np.reshape(inverse_4x4(m.ravel().tolist()), (4, 4)), ref4,
                                   rtol=0, atol=1e-13 * np.max(np.abs(ref4)))
        np.testing.assert_allclose(np.reshape(inverse_3x3(i.ravel().tolist()), (3, 3)), ref3,
                                   rtol=0, atol=1e-13 * np.max(np.abs(ref3)))
    with pytest.raises(np.linalg.LinAlgError):
        inverse_4x4((1.0,) * 16)
    with pytest.raises(np.linalg.LinAlgError):
        inverse_3x3((0.0,) * 9)


def test_unsaturated_mixer_fast_path_equals_mix(airframe):
    from foldquad_core.geometry import allocation_matrix
    from foldquad_core.mixer import mix, mix_unsaturated
    rng = np.random.default_rng(5)
    f_min, f_max = airframe.motor_thrust_min_n, airframe.motor_thrust_max_n
    n_fast = n_sat = 0
    for th in _angle_samples(airframe, 100):
        m = allocation_matrix(th, airframe)
        inv = np.linalg.inv(m)
        for _ in range(10):
            w = np.array([rng.uniform(0.0, 4.0 * f_max), *rng.normal(0.0, 0.1, 2), rng.normal(0.0, 0.02)])
            ref = mix(w, inv, m, f_min, f_max)
            fast = mix_unsaturated(tuple(w.tolist()), tuple(inv.ravel().tolist()), f_min, f_max)
            if ref.saturated:
                # the fast path must hand every saturated case to mix()
                assert fast is None
                n_sat += 1
            else:
                assert fast is not None
                # same products and grouping; numpy's 2-element matmul may round once differently
                np.testing.assert_allclose(fast, ref.thrust_n, rtol=0, atol=1e-14)
                n_fast += 1
    assert n_fast > 100 and n_sat > 100   # both branches exercised
    assert mix_unsaturated((math.nan, 0.0, 0.0, 0.0), tuple(np.eye(4).ravel().tolist()), f_min, f_max) is None


def _sitl_server(seed: int = 4):
    from foldquad_core.airframe import load_airframe
    from foldquad_core.hil.link_config import SITL_CONFIG_FILE, load_link_config
    from foldquad_core.scenario import load_scenario
    from foldquad_sitl.sitl_process import SitlServer, load_sitl_config
    import dataclasses
    link, root = load_link_config(SITL_CONFIG_FILE)
    cfg = load_sitl_config(root, link)
    af = load_airframe()
    sc = dataclasses.replace(load_scenario("hover", af.formation_names), duration_s=0.5)
    return SitlServer(link, cfg, sc, af, seed, log=lambda text: None)


def test_sitl_tick_messages_are_byte_identical_to_the_typed_encoders():
    # GIVEN two SITL servers with the same seed (same noise streams), the plant moving
    from foldquad_core.hil import codec as hc
    from foldquad_core.hil.stream import MavlinkFramer
    from foldquad_core.messages import ActuatorCommand
    fast, ref = _sitl_server(), _sitl_server()
    cmd = ActuatorCommand(0, np.array([0.01, -0.02, 0.005]), 12.0, np.array([0.2, 0.4, 0.6, 0.8]), True)
    fa, fb = MavlinkFramer(1, 25), MavlinkFramer(1, 25)
    for k in range(25):   # past the first GPS fix's 110 ms latency
        # WHEN tick k is built by the float path and by the typed encoders
        wire = fast._tick_wire(k)
        got = fa.encode_many(wire)
        # (and the same items built as messages frame the same bytes: what _tick_messages gives)
        assert MavlinkFramer(1, 25).encode_many(wire) == MavlinkFramer(1, 25).encode_many(
            [hc.mavlink2.mavlink_map[m[0]](*m[1]) if type(m) is tuple else m for m in wire]), k
        sim = ref.sim
        est, tru = sim.estimate(), sim.truth()
        ideal_gc = sim.imu_gc_tuple()[1]   # the IMU's place: the geometric centre
        msgs = [hc.encode_heartbeat()] if k % ref.link.hil_rate_hz == 0 else []
        msgs += [hc.encode_odometry(est, noise_std=ref.noise_std), hc.encode_actuator_status(sim.actuator_status())]
        if k % ref.gt_every == 0:
            msgs.append(hc.encode_ground_truth(hc.GroundTruth(
                tru.time_us, tru.position_ned_m, tru.velocity_ned_m_s, tru.quaternion_wxyz,
                tru.angular_velocity_frd_rad_s, np.array(ideal_gc)), ref.config.home))
        ref.battery.update(sim.motor_thrust_n, sim.armed, ref.tick_us * 1e-6)
        if k % ref.battery_every == 0:
            msgs.append(hc.encode_battery_status(ref.battery.reading(tru.time_us)))
        frame = ref.sensors.frame(sim, k)   # the typed measurements of this tick
        msgs += [hc.encode_hil_gps(fix) for fix in frame.gps]
        msgs += [hc.encode_vision_position(pose) for pose in frame.mocap]
        msgs.append(hc.encode_hil_sensor(frame.imu, mag_frd_gauss=frame.mag.field_frd_gauss))
        # THEN the frames are the same bytes (same values, same noise draws)
        assert got == fb.encode_many(msgs), k
        for s in (fast, ref):
            s.sim.apply(cmd)
            s.sim.advance(s.steps)


def test_hotpaths_bench_short_version_checks_agreement_and_reports_ratios(airframe):
    # the short version of `foldquad bench hotpaths`: every hand-written path agrees with its
    # library version (the bench raises otherwise) and a ratio is reported for each; the
    # ratios themselves are benchmark figures, not asserted here (shared 2-core machine)
    from foldquad.bench.hotpaths import format_report, run_bench
    r = run_bench(calls=20, rounds=1, airframe=airframe, quiet=True)
    names = [c["name"] for c in r["cases"]]
    assert names == ["rigid-body RK4 step", "3x3 inverse (inertia)", "4x4 inverse (allocation)", "motor-detector expected thrusts",
                     "finite check (3-vector)", "MAVLink 2 encode (per message)", "MAVLink 2 parse (per message)"]
    for c in r["cases"]:
        assert c["hand_us"] > 0 and c["library_us"] > 0
        assert c["ratio"] == pytest.approx(c["library_us"] / c["hand_us"], rel=1e-12)
    assert r["all_faster"] == all(c["ratio"] > 1 for c in r["cases"])
    assert "library/hand" in format_report(r)


@pytest.mark.parametrize("values", [
    np.array([0.1, -2.0, 3.0]), np.array([0.1, np.nan, 3.0]), np.array([np.inf, 0.0]), np.array([-np.inf]),
    np.array([]), np.zeros((3, 4)), np.array([[1.0, 2.0], [np.nan, 0.0]]), np.array(5.0), np.array(np.nan),
    np.array([1e308, 1e308, -1e308]),                  # finite, though their sum overflows
    np.array([0.0, 0.0, 0.0, 1.0], dtype=np.float32), np.array([1, 2, 3]),
    (0.5, 1.0, math.nan), [1.0, 2.0], (), [math.inf, -1.0],
])
def test_all_finite_says_what_numpy_all_isfinite_says(values):
    # the tick's finite checks (estimates, commands, arms, MPC solutions: foldquad_core/finite.py) give
    # numpy's answer for every shape and kind they are handed, NaN and both infinities included
    from foldquad_core.finite import all_finite
    assert all_finite(values) is bool(np.all(np.isfinite(values)))
