"""The land detector's two verdicts: near the ground and slow, and PX4's ground contact in a
landing descent (stopped, low thrust) whatever the estimated altitude."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from foldquad_core.config import ConfigError
from foldquad_core.messages import StateEstimate
from firmware_model.mission.commander import LandedState, MavResult
from firmware_model.mission.executor import FlightTaskConfig, LandDetector, LandTask, landing_descent

from test_commander import Loop

HOVER_N = 9.81          # hover thrust of a 1 kg vehicle, N
Q = np.array([1.0, 0.0, 0.0, 0.0])
Z3 = np.zeros(3)


def _est(up_m: float = 0.0, v=(0.0, 0.0, 0.0), rates=(0.0, 0.0, 0.0)) -> StateEstimate:
    return StateEstimate(0, np.array([0.0, 0.0, -up_m]), np.asarray(v, dtype=float), Q,
                         np.asarray(rates, dtype=float))


def _detector(**kw) -> LandDetector:
    det = LandDetector(FlightTaskConfig(**kw), hover_thrust_n=HOVER_N)
    det.reset_airborne()      # in flight
    return det


def test_ground_contact_lands_at_any_estimated_height_after_the_trigger_time():
    # GIVEN a descent commanded, the estimate 0.45 m up (the barometer's drift), stopped, thrust half of hover
    det = _detector(landed_time_s=1.0)
    ground = _est(0.45)
    # WHEN it holds for 1 s (LNDMC_TRIG_TIME); THEN landed at 1.00 s, not before
    assert det.update(10.0, ground, 0.5 * HOVER_N, descending=True) is False
    assert det.update(10.99, ground, 0.5 * HOVER_N, descending=True) is False
    assert det.update(11.0, ground, 0.5 * HOVER_N, descending=True) is True
    assert det.by_ground_contact


@pytest.mark.parametrize("why, est, thrust_ratio, descending", [
    ("no landing descent commanded (a hover at 0.45 m)", _est(0.45), 0.5, False),
    ("thrust 0.9 x hover > FQ_LNDMC_THR 0.85", _est(0.45), 0.90, True),
    ("|vz| 0.26 m/s > LNDMC_Z_VEL_MAX 0.25", _est(0.45, v=(0, 0, 0.26)), 0.5, True),
    ("horizontal 1.6 m/s > LNDMC_XY_VEL_MAX 1.5", _est(0.45, v=(1.6, 0, 0)), 0.5, True),
    ("roll rate 21 deg/s > LNDMC_ROT_MAX 20", _est(0.45, rates=(math.radians(21.0), 0, 0)), 0.5, True),
    ("thrust unknown (NaN)", _est(0.45), math.nan, True),
])
def test_ground_contact_needs_every_condition(why, est, thrust_ratio, descending):
    det = _detector()
    for k in range(301):      # 3 s at 100 Hz: three times the trigger time
        assert det.update(0.01 * k, est, thrust_ratio * HOVER_N, descending) is False, why


def test_a_broken_condition_restarts_the_trigger_time():
    # GIVEN ground contact at 100 Hz from t = 0, broken by one tick at 0.80 s (thrust 0.9 x hover)
    det = _detector(landed_time_s=1.0)
    first = None
    for k in range(301):
        thrust = 0.9 * HOVER_N if k == 80 else 0.5 * HOVER_N
        if det.update(0.01 * k, _est(0.45), thrust, True) and first is None:
            first = k
    # THEN landed 1 s after the restart at 0.81 s, i.e. at 1.81 s (not at 1.00 s)
    assert first == 181


def test_ground_contact_verdict_is_kept_on_the_ground_until_the_motors_lift_it():
    # GIVEN landed by ground contact 0.45 m "up"
    det = _detector(landed_time_s=1.0)
    ground = _est(0.45)
    det.update(0.0, ground, 0.5 * HOVER_N, True)
    assert det.update(1.0, ground, 0.5 * HOVER_N, True) is True
    # THEN disarmed (0 N, no descent any more) it stays landed whatever the estimate's velocity does
    # (measured on GPS: up to 0.51 m/s for 0.1-0.2 s after the disarm) ...
    for k in range(1, 500):
        assert det.update(1.0 + 0.01 * k, _est(0.45, v=(0, 0, 0.9 * (-1) ** k)), 0.0, False) is True
    # ... armed again on the ground at hover thrust and still within 2.5 x LNDMC_Z_VEL_MAX (0.625 m/s): landed
    assert det.update(6.0, _est(0.45, v=(0, 0, -0.6)), HOVER_N, False) is True
    # ... and airborne once the motors push and it climbs at 0.7 m/s; it does not come back at 0.45 m
    assert det.update(6.01, _est(0.46, v=(0, 0, -0.7)), HOVER_N, False) is False
    assert det.update(8.0, ground, 0.0, False) is False
    assert not det.by_ground_contact


def test_take_off_forgets_the_ground_contact_verdict():
    det = _detector(landed_time_s=1.0)
    det.update(0.0, _est(0.45), 0.5 * HOVER_N, True)
    assert det.update(1.0, _est(0.45), 0.5 * HOVER_N, True) is True
    det.reset_airborne()
    assert det.update(1.01, _est(0.45), HOVER_N, False) is False


def test_altitude_verdict_is_unchanged_and_needs_no_descent():
    # near the ground and slow for 1 s: landed (an OFFBOARD descent to the ground), no thrust information
    det = _detector(landed_time_s=1.0)
    assert det.update(0.0, _est(0.05)) is False
    assert det.update(1.0, _est(0.05)) is True and not det.by_ground_contact
    assert det.update(1.01, _est(0.05, v=(0.5, 0, 0))) is False   # sliding: not landed (not kept)


def test_settings_are_validated_with_the_field_named():
    with pytest.raises(ConfigError, match="landed_z_speed_m_s.*MPC_LAND_SPEED"):
        FlightTaskConfig(land_speed_m_s=0.5, landed_z_speed_m_s=0.5)   # PX4: below the landing speed
    with pytest.raises(ValueError, match="landed_thrust_ratio"):
        FlightTaskConfig(landed_thrust_ratio=1.2)
    with pytest.raises(ValueError, match="landed_rotation_deg_s"):
        FlightTaskConfig(landed_rotation_deg_s=0.0)
    with pytest.raises(ValueError, match="hover_thrust_n"):
        LandDetector(FlightTaskConfig(), hover_thrust_n=0.0)


class _BiasedLoop(Loop):
    """The in-process loop, its estimate ``bias_up_m`` above the truth once set (a barometer drift)."""

    bias_up_m = 0.0

    def run(self, seconds: float, until=None) -> None:
        est_of = self.sim.estimate

        def biased():
            e = est_of()
            return dataclasses.replace(e, position_ned_m=e.position_ned_m - np.array([0.0, 0.0, self.bias_up_m]))
        self.sim.estimate = biased
        try:
            super().run(seconds, until)
        finally:
            self.sim.estimate = est_of


# bias: the estimate this far above (+) or below (-) the truth; the largest time from touchdown to the
# disarm: LNDMC_TRIG_TIME 1 s after the thrust fell below 0.85 x hover, which took 0.03 s (high: the
# MPC wants to go on down through the ground) and 0.16 s (low: the vehicle held in the air until the
# landing target moved 2 m further down); measured 1.03 / 1.16 s, + 0.5 s for |vz| and the thrust to settle
@pytest.mark.parametrize("bias_up_m, most_s", [(0.45, 1.5), (-0.45, 1.7)])
def test_landing_on_a_drifted_height_estimate_lands_on_the_ground_and_disarms(bias_up_m, most_s):
    # GIVEN a vehicle hovering at 1.5 m whose height estimate has drifted 0.45 m (GPS + baro)
    lp = _BiasedLoop()
    lp.run(1.2)
    assert lp.com.arm(True).result is MavResult.ACCEPTED
    assert lp.com.takeoff(1.5).result is MavResult.ACCEPTED
    lp.run(15.0, until=lambda e: "take-off complete" in e.text)
    lp.bias_up_m = bias_up_m
    lp.run(3.0)
    # WHEN it lands
    assert lp.com.land().result is MavResult.ACCEPTED
    assert landing_descent(lp.com._active_task()) and isinstance(lp.com._active_task(), LandTask)
    touchdown_s, air_ratio = None, []
    for _ in range(2000):                          # at most 20 s
        lp.run(0.01)
        if touchdown_s is None and lp.pos[2] > -0.01:
            touchdown_s = lp.sim.time_s
        if touchdown_s is None and lp.pos[2] < -0.05:
            air_ratio.append(lp.ctrl.thrust_sent_n / lp.ctrl.airframe.hover_thrust_n)
        assert lp.com.armed or touchdown_s is not None, "disarmed in the air"
        if not lp.com.armed:
            break
    # THEN it is landed and disarmed on the ground (never in the air), the estimate still 0.45 m off ...
    assert not lp.com.armed and "landed, disarmed" in lp.texts()
    assert abs(lp.pos[2]) < 0.01
    assert -lp.com.estimate.position_ned_m[2] == pytest.approx(bias_up_m, abs=0.05)
    assert lp.com.detector.by_ground_contact
    # ... at least LNDMC_TRIG_TIME after touchdown, and within most_s
    landed_after_s = lp.sim.time_s - touchdown_s
    assert 1.0 <= landed_after_s <= most_s, landed_after_s
    # ... while in the air the descent never asked for less than 0.95 x hover (measured 0.975-0.978
    # where it starts from the hover): FQ_LNDMC_THR 0.85 is well clear of it
    assert min(air_ratio) > 0.95, min(air_ratio)
    # ... and it stays on the ground for the pre-arm check and MAV_LANDED_STATE
    lp.run(5.0)
    assert lp.com.landed_state is LandedState.ON_GROUND
    assert lp.com.prearm_check() == (True, "")
