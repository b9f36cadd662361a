"""firmware_model/control/flight_controller.py: FlightController's formation manager and its
hover tick, fed hand-built estimates (no simulator, no process)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from foldquad_core.airframe import UnknownFormationError, formation_angles, load_airframe
from foldquad_core.constants import GRAVITY_M_S2
from foldquad_core.messages import ActuatorStatus, StateEstimate
from firmware_model.control.flight_controller import ControllerTuning, FlightController

RATE_HZ = 100
TICK_US = 1_000_000 // RATE_HZ


def _estimate(t_us: int, position_ned_m=(0.0, 0.0, -2.0)) -> StateEstimate:
    """At rest, level, at ``position_ned_m``."""
    return StateEstimate(t_us, np.array(position_ned_m, dtype=float), np.zeros(3),
                         np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3))


def _status(t_us: int, arm_angles_rad, thrust_each_n: float) -> ActuatorStatus:
    return ActuatorStatus(t_us, np.full(4, thrust_each_n), np.asarray(arm_angles_rad, dtype=float).copy())


def _controller(af, formation: str = "X") -> FlightController:
    return FlightController(af, ControllerTuning.load(), RATE_HZ, formation)


def test_command_formation_ramps_the_servo_targets_along_the_smoothstep_to_the_formation():
    af = load_airframe()
    ctrl = _controller(af, "X")
    assert ctrl.tuning.formation.ramp_profile == "smoothstep"   # the shipped configs/tuning/formation.yaml
    x, h = formation_angles(af, "X"), formation_angles(af, "H")
    hover_n = af.mass_kg * GRAVITY_M_S2 / 4
    ctrl.armed = True
    ctrl.set_waypoints([])
    ctrl.hold_at(np.array([0.0, 0.0, -2.0]))
    # WHEN H is commanded with a 2 s ramp, and the controller then ticks for 2.5 s
    ctrl.command_formation("H", 2.0)
    assert ctrl.formation == "H" and np.array_equal(ctrl.final_servo_targets_rad, h)
    targets, models = [], []
    for k in range(250):
        t_us = k * TICK_US
        cmd = ctrl.step(_estimate(t_us), _status(t_us, ctrl.servo_targets_rad, hover_n))
        targets.append(cmd.arm_angle_targets_rad.copy())
        models.append(ctrl.model)
    # THEN the ramp starts at the first tick after the command plus the law's lead (t0 = lead:
    # the default cascade's morphing preview starts the servos MPC_MORPH_DLY = 100 ms late, 0 for
    # paper and pid) and follows 3p^2 - 2p^3 of p = (t - t0) / 2 s: at 0.5 s 15.625 %, at 1 s
    # 50 %, at 1.5 s 84.375 % of the way X -> H (45 deg -> 0 on every arm); 1e-12 rad: the same
    # float arithmetic
    lead = round(ctrl.formation_lead_s / (TICK_US * 1e-6))        # ticks
    assert ctrl.formation_lead_s == (0.1 if ctrl.tuning.controller.name == "default" else 0.0)
    assert lead + 200 < 250
    for k, frac in ((0, 0.0), (lead, 0.0), (lead + 50, 0.15625), (lead + 100, 0.5), (lead + 150, 0.84375),
                    (lead + 200, 1.0), (249, 1.0)):
        np.testing.assert_allclose(targets[k], x + frac * (h - x), rtol=0, atol=1e-12, err_msg=f"tick {k}")
    # smoothstep, not linear: at a quarter of the ramp a linear ramp would be 25 % of the way
    assert abs(targets[lead + 50][0] - (x[0] + 0.25 * (h[0] - x[0]))) > math.radians(4.0)
    # the targets move monotonically (45 deg -> 0) and never overshoot
    a0 = np.array([t[0] for t in targets])
    assert np.all(np.diff(a0) <= 1e-15) and a0.min() >= -1e-15
    # the switching law flies the commanded formation's model from the command on
    assert ctrl.model_mode == "switching" and set(models) == {"H"}
    # the ramp is over: with the arms measured at H the formation counts as reached
    assert ctrl.formation_reached(h) and not ctrl.formation_reached(x)


def test_command_formation_refuses_what_it_cannot_fly():
    af = load_airframe()
    ctrl = _controller(af)
    before = ctrl.servo_targets_rad.copy()
    with pytest.raises(UnknownFormationError):
        ctrl.command_formation("W")
    with pytest.raises(ValueError, match="transition_time_s"):
        ctrl.command_formation("H", math.nan)
    # nothing was commanded: the arms stay at X
    assert ctrl.formation == "X" and np.array_equal(ctrl.servo_targets_rad, before)
    assert ctrl.arm_trajectory() is None


def test_hover_tick_commands_the_weight():
    af = load_airframe()
    ctrl = _controller(af, "X")
    hover_n = af.mass_kg * GRAVITY_M_S2
    ctrl.armed = True
    ctrl.set_waypoints([])
    ctrl.hold_at(np.array([0.0, 0.0, -2.0]))
    # WHEN the vehicle sits level and still at the held position for 1 s of ticks
    cmds = [ctrl.step(_estimate(k * TICK_US), _status(k * TICK_US, ctrl.servo_targets_rad, hover_n / 4))
            for k in range(100)]
    # THEN every command is finite and the total thrust is m*g within 2 % (no position
    # error, no velocity: the position MPC asks for no acceleration; 2 % leaves room for the
    # cascade's observers, which see no disturbance here), the torque within 1e-3 N m of zero
    for c in cmds:
        assert np.all(np.isfinite(c.torque_nm)) and math.isfinite(c.thrust_n)
        assert c.armed
    thrusts = np.array([c.thrust_n for c in cmds])
    assert np.all(np.abs(thrusts - hover_n) <= 0.02 * hover_n), (thrusts.min(), thrusts.max(), hover_n)
    assert max(float(np.max(np.abs(c.torque_nm))) for c in cmds) <= 1e-3
    # the arms are held at X
    np.testing.assert_array_equal(cmds[-1].arm_angle_targets_rad, formation_angles(af, "X"))


def test_disarmed_tick_commands_no_thrust():
    af = load_airframe()
    ctrl = _controller(af)
    # WHEN disarmed (the default) a tick is flown
    cmd = ctrl.step(_estimate(0), _status(0, ctrl.servo_targets_rad, 0.0))
    # THEN the motors get nothing, whatever the law computed
    assert cmd.armed is False and cmd.thrust_n == 0.0
