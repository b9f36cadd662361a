"""MAV_CMD_INJECT_FAILURE on the running vehicle (foldquad-sitl + foldquad-fc), over pymavlink.

The ground station talks to the controller; the controller forwards the fault to the SITL
on the HIL link; the controller's logic sees only what it measures. Each test flies the
real vehicle in lockstep at ``--speed max``.
"""

from __future__ import annotations

import math
import re
import time

import pytest

from foldquad_core.mavlink2 import mavlink2 as mav

from test_clients import vehicle  # noqa: F401  (fixture: real vehicle + observer on a free port)

pytestmark = pytest.mark.mavlink

INJECT = mav.MAV_CMD_INJECT_FAILURE
MOTOR, SERVO, GYRO, LINK = (mav.FAILURE_UNIT_SYSTEM_MOTOR, mav.FAILURE_UNIT_SYSTEM_SERVO,
                            mav.FAILURE_UNIT_SENSOR_GYRO, mav.FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL)
OK, OFF, STUCK = mav.FAILURE_TYPE_OK, mav.FAILURE_TYPE_OFF, mav.FAILURE_TYPE_STUCK


def texts(v) -> list[str]:
    return [t for _, t in v.observer.telemetry.statustexts]


def wait_text(v, pattern: str, timeout_s: float = 20.0) -> re.Match:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        for t in texts(v):
            m = re.search(pattern, t)
            if m:
                return m
        v.observer.recv(0.1)
    pytest.fail(f"no STATUSTEXT matching {pattern!r}; got {texts(v)[-15:]}")


def take_off(v, alt_m: float = 2.0) -> None:
    obs = v.observer
    # the pre-arm check passes once the land detector agreed (1 s of simulated time)
    end = time.monotonic() + 20.0
    while not obs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, [1]).accepted:
        assert time.monotonic() < end, texts(v)[-5:]
        v.pump(0.2)
    assert obs.command(mav.MAV_CMD_NAV_TAKEOFF, [0, 0, 0, math.nan, math.nan, math.nan,
                                                  obs.home_amsl_m() + alt_m]).accepted
    wait_text(v, "take-off complete", 60.0)


@pytest.mark.xdist_group("shared_vehicle")
def test_gate_and_refusals(shared_vehicle):
    v = shared_vehicle   # shared (tests/conftest.py): SYS_FAILURE_EN goes back to 0 at the end
    obs = v.observer
    # GIVEN SYS_FAILURE_EN = 0 (PX4's default) THEN the command is DENIED with the reason
    r = obs.command(INJECT, [MOTOR, OFF, 1])
    assert r.result == mav.MAV_RESULT_DENIED
    wait_text(v, "SYS_FAILURE_EN")
    _, now = obs.param_set("SYS_FAILURE_EN", 1)
    assert now.value == 1.0
    # a unit the SITL cannot fail: UNSUPPORTED; a bad instance or value: DENIED
    assert obs.command(INJECT, [mav.FAILURE_UNIT_SENSOR_GPS, OFF, 0]).result == mav.MAV_RESULT_UNSUPPORTED
    assert obs.command(INJECT, [MOTOR, STUCK, 1]).result == mav.MAV_RESULT_UNSUPPORTED
    assert obs.command(INJECT, [MOTOR, OFF, 5]).result == mav.MAV_RESULT_DENIED
    assert obs.command(INJECT, [MOTOR, OFF, math.nan]).result == mav.MAV_RESULT_DENIED
    # SYSTEM_MAVLINK_SIGNAL OFF: the vehicle stops hearing the ground station ...
    assert obs.command(INJECT, [LINK, OFF, 0]).accepted
    wait_text(v, r"fault: mavlink_signal off at t=")
    obs.request_message_nowait(mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert obs.wait_for(lambda m: m.get_type() == "AUTOPILOT_VERSION", 1.5) is None
    # ... except the failure injector itself: OK restores the link
    assert obs.command(INJECT, [LINK, OK, 0]).accepted
    obs.request_message_nowait(mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert obs.wait_for(lambda m: m.get_type() == "AUTOPILOT_VERSION", 3.0) is not None
    _, now = obs.param_set("SYS_FAILURE_EN", 0)   # the vehicle as found
    assert now.value == 0.0


def test_stuck_servo_fails_the_formation_change_and_the_vehicle_flies_on(vehicle):
    v = vehicle
    obs = v.observer
    obs.param_set("SYS_FAILURE_EN", 1)
    take_off(v)
    # GIVEN arm 2 stuck at the X formation's 45 deg
    assert obs.command(INJECT, [SERVO, STUCK, 2]).accepted
    wait_text(v, r"fault: servo 2 stuck at t=")
    # WHEN the ground station asks for T (0/90/90/0)
    r = obs.command(31010, [3], final_timeout_s=20.0)
    # THEN the change ends FAILED, and the STATUSTEXT names arm 2 and its angle
    assert r.result == mav.MAV_RESULT_FAILED, r
    wait_text(v, r"formation T failed: arm 2 at 45\.0 deg \(target 90\.0\)")
    wait_text(v, r"servo failure: arm 2 at 45\.0 deg .* model T")
    # and the vehicle holds its hover on the measured arms: (0, 45, 90, 0) deg
    v.pump(3.0)
    tel = obs.telemetry
    assert [round(math.degrees(a), 1) for a in tel.arm_angles_rad] == [0.0, 45.0, 90.0, 0.0]
    n, e, d = tel.position_ned_m
    # 5 cm: the nominal hover holds a few mm; the formation's thrust split changes smoothly
    assert math.hypot(n, e) < 0.05 and d == pytest.approx(-2.0, abs=0.05)
    assert tel.armed
    # further formation changes are refused with the reason
    assert obs.command(31010, [1]).result == mav.MAV_RESULT_DENIED
    wait_text(v, "arm 2 failed")


def test_motor_off_is_detected_within_half_a_second_and_terminates(vehicle):
    v = vehicle
    obs = v.observer
    obs.param_set("SYS_FAILURE_EN", 1)
    take_off(v)
    assert obs.command(INJECT, [MOTOR, OFF, 3]).accepted
    inj = wait_text(v, r"fault: motor 3 off at t=([0-9.]+) s")
    det = wait_text(v, r"motor 3 failure detected: .* action: terminate at t=([0-9.]+) s")
    dt = float(det.group(1)) - float(inj.group(1))
    # the bound: detected within 0.5 s of simulated time from what the controller measures
    assert 0.0 < dt <= 0.5, dt
    assert obs.wait_armed(False, 5.0)
    wait_text(v, "flight terminated")
    print(f"motor 3 off -> detected after {dt * 1000:.0f} ms of simulated time")


def test_sensor_faults_show_in_sys_status_and_block_arming(vehicle):
    v = vehicle
    obs = v.observer
    obs.param_set("SYS_FAILURE_EN", 1)
    gyro_bit, baro_bit = mav.MAV_SYS_STATUS_SENSOR_3D_GYRO, mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    mag_bit = mav.MAV_SYS_STATUS_SENSOR_3D_MAG

    def health() -> int:
        ss = obs.request_message(mav.MAVLINK_MSG_ID_SYS_STATUS, "SYS_STATUS", timeout_s=3.0)
        assert ss is not None
        return ss.onboard_control_sensors_health

    # GIVEN a healthy vehicle on the ground
    end = time.monotonic() + 20
    while not health() & mav.MAV_SYS_STATUS_PREARM_CHECK:
        assert time.monotonic() < end
        v.pump(0.3)
    assert health() & (gyro_bit | baro_bit | mag_bit) == gyro_bit | baro_bit | mag_bit
    # WHEN the gyro is switched off, the barometer reads wrong and the magnetometer sticks
    assert obs.command(INJECT, [GYRO, OFF, 1]).accepted
    assert obs.command(INJECT, [mav.FAILURE_UNIT_SENSOR_BARO, mav.FAILURE_TYPE_WRONG, 0]).accepted
    assert obs.command(INJECT, [mav.FAILURE_UNIT_SENSOR_MAG, STUCK, 0]).accepted
    # THEN the controller finds each from the readings alone
    wait_text(v, r"sensor failure: gyro no data")
    wait_text(v, r"sensor failure: baro implausible readings")
    wait_text(v, r"sensor failure: mag stuck")
    v.pump(1.5)
    h = health()
    assert not h & gyro_bit and not h & baro_bit and not h & mag_bit
    assert not h & mav.MAV_SYS_STATUS_PREARM_CHECK
    assert h & mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL      # the accelerometer is fine
    r = obs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, [1])
    assert r.result == mav.MAV_RESULT_DENIED
    wait_text(v, r"pre-arm check failed: sensor failure")
    # OK clears them; healthy again after 1 s of good readings
    for unit in (GYRO, mav.FAILURE_UNIT_SENSOR_BARO, mav.FAILURE_UNIT_SENSOR_MAG):
        assert obs.command(INJECT, [unit, OK, 0]).accepted
    wait_text(v, r"sensor gyro healthy again")
    wait_text(v, r"sensor baro healthy again")
    # ... and on the onboard EKF (the default) the health bits also wait for the EKF's own verdict:
    # it trusts a sensor it had left out again once its innovations have passed for
    # FQ_EKF_RECOV_T (5 s) after its failing share decayed (~3.3 x FQ_EKF_FAULT_T = 3.3 s): ~8.5 s
    # of simulation at most, 20 s of wall time for a loaded machine
    end = time.monotonic() + 20
    while health() & (gyro_bit | baro_bit | mag_bit) != gyro_bit | baro_bit | mag_bit:
        assert time.monotonic() < end, health()
        v.pump(0.5)


@pytest.mark.parametrize("ftype", [mav.FAILURE_TYPE_WRONG, mav.FAILURE_TYPE_GARBAGE])
def test_gyro_fault_on_the_ekf_lands_in_place(tmp_path, ftype):
    """Issue 17 over MAVLink: MAV_CMD_INJECT_FAILURE gyro WRONG / GARBAGE in a hover on the EKF with motion
    capture. The EKF flies on the motion capture's rates, clears the gyro's health bit within 3 s and the
    failsafe lands where the vehicle is (STATUSTEXT naming the gyro)."""
    import numpy as np

    from foldquad_core.flight_log import read_flight_log
    from foldquad_sitl.sitl_process import SITL_COLUMNS
    from test_clients import running_vehicle, wait_landed

    with running_vehicle(tmp_path, ["--estimator", "ekf", "--aiding", "mocap"]) as v:
        obs = v.observer
        obs.param_set("SYS_FAILURE_EN", 1)
        # GIVEN a hover at 2 m on the EKF
        take_off(v)
        v.pump(2.0)
        # WHEN the gyro fails
        assert obs.command(INJECT, [GYRO, ftype, 0]).accepted
        # THEN the EKF says so, the failsafe lands, the health bit is cleared
        wait_text(v, r"EKF: gyro no longer trusted")
        wait_text(v, r"failsafe: gyro lost: .* -> land")
        ss = obs.request_message(mav.MAVLINK_MSG_ID_SYS_STATUS, "SYS_STATUS", timeout_s=3.0)
        assert ss is not None and not ss.onboard_control_sensors_health & mav.MAV_SYS_STATUS_SENSOR_3D_GYRO
        assert wait_landed(obs, 60.0)
        wait_text(v, r"landed, disarmed", 30.0)    # COM_DISARM_LAND 2 s after the land detector
    sitl_log = (tmp_path / "run" / "sitl.log").read_text()
    fc_log = (tmp_path / "run" / "fc.log").read_text()
    t_fault = float(re.search(r"fault: gyro \w+ at t=([0-9.]+) s", sitl_log).group(1))
    t_lost = float(re.search(r"failsafe: gyro_lost at t=([0-9.]+) s", fc_log).group(1))
    # the health bit within 3 s of the fault (measured 0.05 s GARBAGE, 0.8-1.5 s WRONG)
    assert 0.0 < t_lost - t_fault <= 3.0, (t_fault, t_lost)
    assert "attitude failure" not in fc_log and "blind descent" not in fc_log
    log = read_flight_log(tmp_path / "run" / "sitl_log.arrows")
    t = log.columns["t_us"] * 1e-6
    x, y, z = (log.columns[c] for c in ("x_m", "y_m", "z_m"))
    k0 = int(np.argmax(t >= t_fault))
    hold = np.array([x[k0], y[k0]])
    hor = np.hypot(x[k0:] - hold[0], y[k0:] - hold[1])
    # no fly-away: within 1.5 m of where it was (measured <= 0.05 m); on the ground within 0.15 m of it
    assert hor.max() < 1.5, hor.max()
    assert abs(z[-1]) < 0.01 and hor[-1] < 0.15, (z[-1], hor[-1])
    print(f"gyro {ftype}: fault t={t_fault:.2f} s, gyro_lost +{t_lost - t_fault:.2f} s, max horizontal "
          f"{hor.max():.3f} m, on the ground {hor[-1]:.3f} m from the hold point")


def test_gyro_wrong_with_gps_aiding_terminates_where_it_is(tmp_path):
    """Issue 17 over MAVLink with GPS aiding: MAV_CMD_INJECT_FAILURE gyro WRONG (turned 90 deg about z) in a
    hover. Nothing replaces the gyro without motion capture; its angular acceleration departs from the motor
    torques' (FQ_GYR_TQ_GATE) within ~0.1 s: the health bit is cleared, the flight terminated, and the
    vehicle falls where it was, long before the attitude failure detector would have seen the tumble."""
    import numpy as np

    from foldquad_core.flight_log import read_flight_log
    from test_clients import running_vehicle

    with running_vehicle(tmp_path, ["--estimator", "ekf", "--aiding", "gps"]) as v:
        obs = v.observer
        obs.param_set("SYS_FAILURE_EN", 1)
        # GIVEN a hover at 2 m on the EKF with GPS: home (HOME_POSITION) is known once the EKF has its origin,
        # asked before arming (asked after, its wall-clock wait let COM_DISARM_LAND disarm at --speed max)
        wait_text(v, r"EKF: origin set")
        end = time.monotonic() + 10.0
        while obs.home_amsl_m() is None:
            assert time.monotonic() < end, texts(v)[-5:]
        take_off(v)
        v.pump(2.0)
        # WHEN the gyro turns WRONG
        assert obs.command(INJECT, [GYRO, mav.FAILURE_TYPE_WRONG, 0]).accepted
        # THEN the EKF names the check, the failsafe terminates, the health bit is cleared
        wait_text(v, r"EKF: gyro no longer trusted \(angular acceleration")
        wait_text(v, r"failsafe: gyro lost: .* -> terminate")
        ss = obs.request_message(mav.MAVLINK_MSG_ID_SYS_STATUS, "SYS_STATUS", timeout_s=3.0)
        assert ss is not None and not ss.onboard_control_sensors_health & mav.MAV_SYS_STATUS_SENSOR_3D_GYRO
        v.pump(2.0)
    sitl_log = (tmp_path / "run" / "sitl.log").read_text()
    fc_log = (tmp_path / "run" / "fc.log").read_text()
    t_fault = float(re.search(r"fault: gyro \w+ at t=([0-9.]+) s", sitl_log).group(1))
    t_lost = float(re.search(r"failsafe: gyro_lost at t=([0-9.]+) s", fc_log).group(1))
    # the health bit within 3 s of the fault (measured by hand 0.15 s; in process 0.11-0.18 s over seeds 1-5)
    assert 0.0 < t_lost - t_fault <= 3.0, (t_fault, t_lost)
    assert "attitude failure" not in fc_log
    log = read_flight_log(tmp_path / "run" / "sitl_log.arrows")
    t = log.columns["t_us"] * 1e-6
    x, y, z = (log.columns[c] for c in ("x_m", "y_m", "z_m"))
    k0 = int(np.argmax(t >= t_fault))
    hor = np.hypot(x[k0:] - x[k0], y[k0:] - y[k0])
    # fell from 2 m within 0.3 m of where it was (the 1.5 m; measured 0.065 m by hand, 0.013 m here), on the ground
    assert hor.max() < 0.3 and abs(z[-1]) < 0.01, (hor.max(), z[-1])
    print(f"gyro WRONG, GPS: fault t={t_fault:.2f} s, gyro_lost +{t_lost - t_fault:.2f} s, max horizontal "
          f"{hor.max():.3f} m")
