"""Plant: rigid body, motor and servo dynamics, ground contact, rates, open-loop hover, benchmark."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp  # osqp's dependency; an independent ODE solver for lift-off

from foldquad_core.airframe import formation_angles
from foldquad_core.constants import GRAVITY_M_S2
from foldquad.bench.plant import NumpyBody, numpy_rk4_step, run_bench
from foldquad_core.geometry import hover_thrusts_n, inertia_blended_kgm2
from foldquad_core.messages import ActuatorCommand
from foldquad_sitl.actuators import lag_factor, motor_step, servo_step
from foldquad_sitl.rigid_body import (
    RigidBodyParams,
    angular_momentum_world,
    derivative,
    rk4_step,
    rotation_matrix,
    rotational_energy,
)
from foldquad_sitl.simulator import SimulatorConfig

FORMATIONS = ("X", "H", "Y", "T")
DT = 1e-3  # the default 1 kHz physics step, s


def _body(inertia: np.ndarray, mass_kg: float = 1.0, drag: float = 0.0) -> RigidBodyParams:
    return RigidBodyParams(mass_kg, tuple(float(v) for v in inertia.ravel()),
                           tuple(float(v) for v in np.linalg.inv(inertia).ravel()), drag)


def _command(airframe, formation: str, thrust_n: float, torque=(0.0, 0.0, 0.0), armed: bool = True):
    return ActuatorCommand(0, np.asarray(torque, float), thrust_n, formation_angles(airframe, formation), armed)


# -- rigid body ------------------------------------------------------------------------------
@pytest.mark.parametrize("arms_deg", [(0, 90, 90, 0), (10, 80, 35, 60)], ids=["T", "asymmetric"])
def test_torque_free_spin_conserves_momentum_and_energy(airframe, arms_deg):
    # GIVEN a body with the plant's inertia (T: diagonal, Ixx≠Iyy≠Izz; the asymmetric arm set
    # adds products of inertia), a generic attitude and ω = (3, 1, 2) rad/s, no thrust or torque
    inertia = inertia_blended_kgm2(np.radians(arms_deg), airframe)
    p = _body(inertia, airframe.mass_kg)
    q = np.array([0.9, 0.1, -0.3, 0.2])
    q /= np.linalg.norm(q)
    s = (0.0, 0.0, -10.0, 0.0, 0.0, 0.0, *q, 3.0, 1.0, 2.0)
    h0 = np.array(angular_momentum_world(s, p))
    e0 = rotational_energy(s, p)
    w_change = 0.0
    # WHEN RK4 runs at 1 kHz for 10 s
    for _ in range(10_000):
        s = rk4_step(s, DT, 0.0, 0.0, 0.0, 0.0, p)
        w_change = max(w_change, float(np.linalg.norm(np.subtract(s[10:13], (3.0, 1.0, 2.0)))))
    # THEN world angular momentum and rotational energy drift < 1e-6 (relative); RK4's local
    # error at |ω|·dt ≈ 4e-3 is ~1e-12 per step, so 1e-6 leaves room without hiding a wrong term
    assert np.linalg.norm(np.array(angular_momentum_world(s, p)) - h0) / np.linalg.norm(h0) < 1e-6
    assert abs(rotational_energy(s, p) - e0) / e0 < 1e-6
    assert w_change > 0.5  # the body really tumbles (ω moves in the body frame)


def test_constant_roll_torque_spins_up_about_x(airframe):
    # About a principal axis ω×Iω = 0: ωx = τ·t/Ixx, roll = ½·τ·t²/Ixx; +τx rolls right (FRD).
    inertia = inertia_blended_kgm2(formation_angles(airframe, "X"), airframe)
    p = _body(inertia)
    s = (0.0,) * 6 + (1.0, 0.0, 0.0, 0.0) + (0.0,) * 3
    tau, t = 1e-3, 0.5
    for _ in range(500):
        s = rk4_step(s, DT, 0.0, tau, 0.0, 0.0, p)
    ixx = inertia[0, 0]
    assert s[10] == pytest.approx(tau * t / ixx, rel=1e-12)
    roll = 0.5 * tau * t * t / ixx
    np.testing.assert_allclose(s[6:10], [math.cos(roll / 2), math.sin(roll / 2), 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(s[11:13], 0.0, atol=1e-15)


def test_thrust_acts_along_body_minus_z(airframe):
    # Nose up by θ (FRD pitch > 0) with T = m·g/cos θ: level flight accelerating backwards.
    theta = 0.1
    p = _body(np.diag([0.004, 0.004, 0.007]))
    s = (0.0,) * 6 + (math.cos(theta / 2), 0.0, math.sin(theta / 2), 0.0) + (0.0,) * 3
    d = derivative(s, GRAVITY_M_S2 / math.cos(theta), 0.0, 0.0, 0.0, p)
    np.testing.assert_allclose(d[3:6], [-GRAVITY_M_S2 * math.tan(theta), 0.0, 0.0], atol=1e-14)


def test_free_fall_with_linear_drag_matches_the_closed_form(airframe, make_sim):
    # GIVEN a disarmed vehicle released at rest 100 m up (drag c, mass m)
    sim = make_sim("X", initial_position_ned_m=(0.0, 0.0, -100.0))
    sim.advance(2000)
    m, c, g, t = airframe.mass_kg, airframe.drag_coefficient_n_s_m, GRAVITY_M_S2, 2.0
    v = m * g / c * (1.0 - math.exp(-c * t / m))
    z = -100.0 + m * g / c * (t - m / c * (1.0 - math.exp(-c * t / m)))
    truth = sim.truth()
    # THEN RK4 reproduces v(t), z(t) (error ~dt⁴: far below 1e-9)
    assert truth.velocity_ned_m_s[2] == pytest.approx(v, abs=1e-9)
    assert truth.position_ned_m[2] == pytest.approx(z, abs=1e-9)
    assert not sim.on_ground


def test_numpy_baseline_is_the_same_rk4_step(airframe):
    # The benchmark's numpy baseline must compute the same step as the scalar RK4 it is compared to.
    rng = np.random.default_rng(5)
    inertia = inertia_blended_kgm2(np.radians([10.0, 80.0, 35.0, 60.0]), airframe)
    p = RigidBodyParams(1.0, tuple(inertia.ravel()), tuple(np.linalg.inv(inertia).ravel()), 0.01,
                        (1.0, -0.5, 0.2))
    body = NumpyBody.from_params(p)
    for _ in range(20):
        q = rng.normal(size=4)
        s = np.r_[rng.normal(size=6), q / np.linalg.norm(q), rng.normal(size=3)]
        thrust, tau = rng.uniform(0, 20), rng.normal(0, 0.05, 3)
        ref = rk4_step(tuple(s), DT, thrust, *tau, p)
        np.testing.assert_allclose(numpy_rk4_step(s, DT, thrust, tau, body), ref, rtol=1e-12, atol=1e-14)


# -- open-loop hover ----------------------------------------------------------------------------
@pytest.mark.parametrize("name", FORMATIONS)
def test_open_loop_hover_holds_position(airframe, make_sim, name):
    # GIVEN the vehicle at 2 m altitude, arms in the formation, motors already at hover thrust
    sim = make_sim(name, initial_position_ned_m=(0.0, 0.0, -2.0))
    sim.motor_thrust_n = [float(f) for f in hover_thrusts_n(formation_angles(airframe, name), airframe)]
    sim.apply(_command(airframe, name, airframe.hover_thrust_n))
    np.testing.assert_allclose(sim.truth().position_ned_m, [0.0, 0.0, -2.0], atol=1e-15)
    # WHEN the hover wrench goes through the mixer for 10 s, open loop, no noise
    worst = 0.0
    for _ in range(100):
        sim.advance(100)
        worst = max(worst, float(np.max(np.abs(sim.truth().position_ned_m - [0.0, 0.0, -2.0]))))
    # THEN the geometric centre stays within 1 mm (any torque about the CoG of 1e-6 N·m would
    # tilt the vehicle and carry it metres away in 10 s) and the attitude stays level
    assert worst < 1e-3
    np.testing.assert_allclose(sim.truth().quaternion_wxyz, [1.0, 0.0, 0.0, 0.0], atol=1e-9)
    assert not sim.on_ground


def test_moving_arms_shift_the_body_not_the_cog(airframe, make_sim):
    # With no external force but gravity, folding the arms moves the GC, not the CoG (free fall).
    sim = make_sim("H", initial_position_ned_m=(0.0, 0.0, -50.0))
    sim.apply(_command(airframe, "T", 0.0, armed=False))
    sim.advance(1000)
    m, c, g = airframe.mass_kg, airframe.drag_coefficient_n_s_m, GRAVITY_M_S2
    z_cog = -50.0 + m * g / c * (1.0 - m / c * (1.0 - math.exp(-c / m)))
    np.testing.assert_allclose(sim.state[0:3], [0.0, 0.0, z_cog], atol=1e-9)
    c_t = np.array(sim.cog_offset_m)
    assert c_t[0] < -1e-3  # the arms did reach T (CoG behind the GC)
    np.testing.assert_allclose(sim.truth().position_ned_m, np.array(sim.state[0:3]) - c_t, atol=1e-12)


# -- actuators ------------------------------------------------------------------------------------
def test_servo_0_to_90_arrives_in_the_configured_time(airframe):
    # GIVEN rate limit r and lag τs from the config, four servos commanded 0 → 90°
    r, tau = airframe.servo_rate_limit_rad_s, airframe.servo_time_constant_s
    alpha = lag_factor(DT, tau)
    t_rate = (math.pi / 2) / r
    ang, sp = [0.0] * 4, [0.0] * 4
    angles = []
    for _ in range(int(round((t_rate + 8 * tau) / DT))):
        prev = ang
        ang, sp = servo_step(ang, sp, [math.pi / 2] * 4, DT, r, alpha, airframe.servo_min_rad,
                             airframe.servo_max_rad)
        # rate limit respected at every step (a first-order lag of a ramp never outruns it)
        assert max(a - b for a, b in zip(ang, prev)) <= r * DT + 1e-15
        angles.append(ang[0])
    t = DT * np.arange(1, len(angles) + 1)
    angles = np.asarray(angles)
    # never outside [0, 90°]
    assert angles.min() >= 0.0 and angles.max() <= math.pi / 2
    # not arrived (within 0.5°) before (π/2)/r: the rate limit alone needs that long
    assert np.all(angles[t < t_rate] < math.radians(89.5))
    # within 0.5° of 90° by (π/2)/r + 5·τs (lag error after the ramp r·τs·e⁻⁵ ≈ 0.09° here)
    assert np.all(np.abs(angles[t >= t_rate + 5 * tau] - math.pi / 2) < math.radians(0.5))


def test_servo_targets_outside_the_range_are_clamped(airframe):
    alpha = lag_factor(DT, airframe.servo_time_constant_s)
    ang, sp = [0.5] * 4, [0.5] * 4
    lo, hi = airframe.servo_min_rad, airframe.servo_max_rad
    seen = []
    for _ in range(1000):
        ang, sp = servo_step(ang, sp, [3.0, -1.0, 2.0, -0.2], DT, airframe.servo_rate_limit_rad_s, alpha, lo, hi)
        seen.extend(ang)
    assert min(seen) >= lo and max(seen) <= hi
    np.testing.assert_allclose(ang, [hi, lo, hi, lo], atol=1e-12)


def test_simulator_servos_settle_exactly_on_the_formation(airframe, make_sim):
    # H → T moves arms 2, 3 by 90°; after arrival the angles snap to the targets and the plant
    # inertia is the T table.
    sim = make_sim("H", initial_position_ned_m=(0.0, 0.0, -50.0))
    sim.apply(_command(airframe, "T", 0.0, armed=False))
    r, tau = airframe.servo_rate_limit_rad_s, airframe.servo_time_constant_s
    arm2 = []
    for _ in range(2000):
        sim.step()
        arm2.append(sim.arm_angles_rad[1])
    arm2 = np.asarray(arm2)
    t = DT * np.arange(1, arm2.size + 1)
    t_rate = (math.pi / 2) / r
    assert np.all(arm2[t < t_rate] < math.radians(89.5))
    assert np.all(np.abs(arm2[t >= t_rate + 5 * tau] - math.pi / 2) < math.radians(0.5))
    assert sim.arm_angles_rad == list(formation_angles(airframe, "T"))
    # geometry refreshed at most 1e-9 rad before the snap: table reproduced to ~1e-9 relative
    np.testing.assert_allclose(np.diag(sim.inertia_kgm2), airframe.formation("T").inertia_table_kgm2, rtol=1e-8)


def test_motor_lag_reaches_63_percent_in_one_time_constant(airframe):
    tau = airframe.motor_time_constant_s
    alpha = lag_factor(DT, tau)
    f = [0.0] * 4
    cmd = [5.0, 1.0, 3.0, 6.0]
    history = []
    for _ in range(int(round(2 * tau / DT))):
        f = motor_step(f, cmd, alpha, airframe.motor_thrust_min_n, airframe.motor_thrust_max_n, True)
        history.append(list(f))
    at_tau = np.asarray(history[int(round(tau / DT)) - 1]) / cmd
    at_half_tau = np.asarray(history[int(round(tau / DT / 2)) - 1]) / cmd
    # 1 − e⁻¹ = 63.2 % at t = τ (±2 % as the issue states) and clearly not yet at τ/2 (39 %)
    np.testing.assert_allclose(at_tau, 1.0 - math.exp(-1.0), rtol=0.02)
    assert np.all(at_half_tau < 0.45)


def test_motor_commands_are_saturated_and_disarm_stops_them(airframe):
    alpha = lag_factor(DT, airframe.motor_time_constant_s)
    f = [0.0] * 4
    for _ in range(1000):
        f = motor_step(f, [9.0, -3.0, 2.0, float("inf")], alpha, airframe.motor_thrust_min_n,
                       airframe.motor_thrust_max_n, True)
    np.testing.assert_allclose(f, [airframe.motor_thrust_max_n, airframe.motor_thrust_min_n, 2.0,
                                   airframe.motor_thrust_max_n], atol=1e-12)
    for _ in range(1000):
        f = motor_step(f, [3.0] * 4, alpha, airframe.motor_thrust_min_n, airframe.motor_thrust_max_n, False)
    np.testing.assert_allclose(f, 0.0, atol=1e-12)


# -- rates ----------------------------------------------------------------------------------------
def test_physics_rate_must_be_an_integer_multiple_of_the_control_rate():
    with pytest.raises(ValueError) as exc:
        SimulatorConfig(physics_rate_hz=1000, control_rate_hz=300)
    msg = str(exc.value)
    assert "physics_rate_hz (1000)" in msg and "control_rate_hz (300)" in msg
    with pytest.raises(ValueError, match="must be positive"):
        SimulatorConfig(physics_rate_hz=1000, control_rate_hz=0)
    assert SimulatorConfig(physics_rate_hz=1000, control_rate_hz=250).steps_per_tick == 4
    assert SimulatorConfig().steps_per_tick == 10


def test_simulation_clock_counts_physics_steps(make_sim):
    sim = make_sim("X", physics_rate_hz=400, control_rate_hz=100)
    sim.advance(1000)
    assert sim.dt_s == 1.0 / 400 and sim.time_us == 2_500_000 and sim.time_s == pytest.approx(2.5, rel=1e-15)


# -- ground ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("name,thrust_factor,armed", [("X", 0.0, False), ("T", 0.0, False), ("T", 0.9, True)])
def test_vehicle_below_its_weight_stays_on_the_ground(airframe, make_sim, name, thrust_factor, armed):
    sim = make_sim(name)
    sim.apply(_command(airframe, name, thrust_factor * airframe.hover_thrust_n, armed=armed))
    for _ in range(1000):
        sim.step()
        assert abs(sim.truth().position_ned_m[2]) < 1e-9
    assert sim.on_ground
    np.testing.assert_allclose(sim.truth().velocity_ned_m_s, 0.0, atol=0)
    # level; yaw may keep ~1e-18 rad from the mixer's rounding residue in τz (yaw is kept on contact)
    np.testing.assert_allclose(sim.truth().quaternion_wxyz, [1.0, 0.0, 0.0, 0.0], atol=1e-15)


def _liftoff_altitude(airframe, f_cmd_n: float, t_end_s: float) -> float:
    """Independent 1-D model: continuous motor lag, lift-off when thrust exceeds the weight."""
    m, tau, c = airframe.mass_kg, airframe.motor_time_constant_s, airframe.drag_coefficient_n_s_m
    w = m * GRAVITY_M_S2
    t_lift = -tau * math.log(1.0 - w / f_cmd_n)

    def rhs(t, y):  # y = (altitude up, climb rate)
        return [y[1], (f_cmd_n * (1.0 - math.exp(-t / tau)) - w - c * y[1]) / m]

    sol = solve_ivp(rhs, (t_lift, t_end_s), [0.0, 0.0], rtol=1e-10, atol=1e-12)
    return float(sol.y[0, -1])


@pytest.mark.parametrize("name", ["X", "T"])
def test_thrust_above_the_weight_lifts_off_level(airframe, make_sim, name):
    # GIVEN the vehicle on the ground, motors off, then 1.2·m·g commanded with zero torque
    sim = make_sim(name)
    f_cmd = 1.2 * airframe.hover_thrust_n
    sim.apply(_command(airframe, name, f_cmd))
    sim.advance(1000)
    # THEN after 1 s it climbs as the 1-D model says (1 %: the plant holds each step's thrust
    # from the end of the step, a ≈ dt/2 lead worth ~0.2 % of the altitude)
    truth = sim.truth()
    assert not sim.on_ground
    assert -truth.position_ned_m[2] == pytest.approx(_liftoff_altitude(airframe, f_cmd, 1.0), rel=0.01)
    # and the thrust is distributed about the CoG (T: 3.5/1.4 N split), so it stays level
    np.testing.assert_allclose(truth.quaternion_wxyz, [1.0, 0.0, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(truth.position_ned_m[:2], 0.0, atol=1e-9)


def test_initial_position_is_the_geometric_centre(airframe, make_sim):
    sim = make_sim("T", initial_position_ned_m=(1.0, -2.0, -3.0), initial_yaw_rad=0.7)
    np.testing.assert_allclose(sim.truth().position_ned_m, [1.0, -2.0, -3.0], atol=1e-15)
    r = np.reshape(rotation_matrix(*sim.state[6:10]), (3, 3))
    np.testing.assert_allclose(sim.state[0:3], np.array([1.0, -2.0, -3.0]) + r @ sim.cog_offset_m, atol=1e-15)


# -- the benchmark runs and reports what it promises -----------------------------------------
def test_run_bench_reports_every_figure(airframe, capsys):
    r = run_bench(hover_steps=200, transition_steps=200, baseline_calls=50, flight_s=0.2,
                  warmup_steps=20, airframe=airframe)
    out = capsys.readouterr().out
    for key in ("hover", "hover_mixer_step", "hover_cached_step", "transition", "rk4_scalar", "rk4_numpy"):
        s = r[key]
        assert 0.0 < s["median_us"] <= s["p90_us"] <= s["p99_us"], key
    assert r["transition"]["moving_fraction"] > 0.5  # the transition case really moves the arms
    assert r["flight_paper"]["geometry_refresh_steps"] > 0 and r["flight_hover"]["geometry_refresh_steps"] == 0
    assert r["numpy_over_scalar_rk4"] == pytest.approx(r["rk4_numpy"]["median_us"] / r["rk4_scalar"]["median_us"])
    assert "s of flight costs" in out and "numpy RK4 / scalar RK4" in out


def test_non_finite_command_is_rejected_and_previous_kept(make_sim):
    # GIVEN a hovering-armed simulator with a valid command applied
    import math as _m
    from foldquad_core.messages import ActuatorCommand as _Cmd
    sim = make_sim("X", initial_position_ned_m=(0.0, 0.0, -2.0))
    good = _Cmd(0, np.zeros(3), sim.airframe.hover_thrust_n, np.full(4, _m.radians(45.0)), True)
    sim.apply(good)
    # WHEN a command with a NaN torque arrives
    sim.apply(_Cmd(0, np.array([np.nan, 0.0, 0.0]), 5.0, np.full(4, _m.radians(45.0)), True))
    sim.advance(50)
    # THEN it is counted and the previous wrench stays; motors stay finite
    assert sim.rejected_commands == 1
    assert sim.wrench_setpoint[0] == pytest.approx(sim.airframe.hover_thrust_n, rel=1e-12)
    assert np.all(np.isfinite(sim.motor_thrust_n))
