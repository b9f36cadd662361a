"""Failure injection: the fault vocabulary, the plant and sensor faults of the SITL, scenario ``faults:``."""

from __future__ import annotations

import math

import numpy as np
import pytest

from foldquad_core.airframe import formation_angles
from foldquad_core.config import ConfigError, Section
from foldquad_core.faults import (Fault, FailureType, FailureUnit, FaultRefused, fault_from_names, fault_log_line,
                                  make_fault)
from foldquad_core.mavlink2 import mavlink2 as mav
from foldquad_core.messages import ActuatorCommand
from foldquad_core.scenario import scenario_from_section
from foldquad_sitl.fault_injection import (GARBAGE_GYRO_RAD_S, WRONG_BARO_OFFSET_HPA, FaultConfig, SensorFaults,
                                           SitlFaults)
from foldquad_sitl.hil_sensors import pressure_altitude_m
from foldquad_sitl.simulator import Simulator, SimulatorConfig


# -- vocabulary ------------------------------------------------------------------------------
def test_enum_values_are_the_common_dialects():
    assert int(FailureUnit.SYSTEM_MOTOR) == mav.FAILURE_UNIT_SYSTEM_MOTOR == 101
    assert int(FailureUnit.SYSTEM_SERVO) == 102 and int(FailureUnit.SENSOR_BARO) == 3
    assert int(FailureType.STUCK) == mav.FAILURE_TYPE_STUCK == 2 and int(FailureType.SLOW) == 5


@pytest.mark.parametrize("params, unsupported, field", [
    ((4, 1, 0), True, "unit"),          # GPS: not simulated
    ((101, 2, 1), True, "type"),        # motor STUCK: not simulated
    ((102, 1, 1), True, "type"),        # servo OFF: not simulated
    ((101, 1, 5), False, "instance"),   # there are four motors
    ((0, 1, 2), False, "instance"),     # one gyro
    ((101, 1.5, 1), False, "type"),
    ((math.nan, 1, 1), False, "unit"),
    ((101, 1, math.inf), False, "instance"),
])
def test_make_fault_refuses_with_a_reason(params, unsupported, field):
    with pytest.raises(FaultRefused) as e:
        make_fault(*params)
    assert e.value.unsupported is unsupported and e.value.field == field


def test_fault_instances_and_log_line():
    f = make_fault(101.0, 1.0, 2.0)
    assert f == Fault(FailureUnit.SYSTEM_MOTOR, FailureType.OFF, 2) and f.instances == (2,)
    assert make_fault(102, 2, 0).instances == (1, 2, 3, 4)
    assert fault_log_line(f, 12.3449) == "fault: motor 2 off at t=12.34 s"
    assert fault_log_line(make_fault(0, 3, 0), 1.0) == "fault: gyro garbage at t=1.00 s"
    assert fault_from_names("servo", "stuck", 3) == Fault(FailureUnit.SYSTEM_SERVO, FailureType.STUCK, 3)


# -- plant faults ----------------------------------------------------------------------------
def _sim(airframe, formation="X"):
    return Simulator(airframe, SimulatorConfig(), np.random.default_rng(0), formation)


def test_motor_off_spins_down_with_the_motor_lag_and_ignores_commands(airframe):
    sim = _sim(airframe)
    cmd = ActuatorCommand(0, np.zeros(3), 12.0, formation_angles(airframe, "X"), True)
    sim.apply(cmd)
    sim.advance(300)
    f0 = list(sim.motor_thrust_n)
    assert min(f0) > 2.9   # 12 N over four motors, settled
    # WHEN motor 2 fails (index 1)
    SitlFaults(sim, FaultConfig(), (), np.random.default_rng(1), lambda s: None).inject(
        make_fault(101, 1, 2), sim.time_s, "test")
    tau = airframe.motor_time_constant_s
    n = int(round(tau / sim.dt_s))
    sim.advance(n)
    # THEN after one time constant it is at exp(-1) of its thrust (discrete lag: 1e-3 rel)
    assert sim.motor_thrust_n[1] == pytest.approx(f0[1] * math.exp(-1.0), rel=2e-2)
    sim.advance(10 * n)
    assert sim.motor_thrust_n[1] < 1e-3 * f0[1]
    # the others still follow the mixer
    assert min(sim.motor_thrust_n[i] for i in (0, 2, 3)) > 2.0


def test_servo_stuck_keeps_the_angle_and_ok_releases_it(airframe):
    sim = _sim(airframe, "Y")   # (45, 0, 0, 45)
    faults = SitlFaults(sim, FaultConfig(), (), np.random.default_rng(1), lambda s: None)
    t_angles = formation_angles(airframe, "T")   # (0, 90, 90, 0)
    sim.apply(ActuatorCommand(0, np.zeros(3), 0.0, t_angles, False))
    sim.advance(100)   # 450 deg/s: 0.1 s moves 45 deg
    a2 = sim.arm_angles_rad[1]
    assert 0.3 < a2 < 1.5
    faults.inject(make_fault(102, 2, 2), sim.time_s, "test")
    sim.advance(1000)
    # THEN arm 2 has not moved at all; the others reached T
    assert sim.arm_angles_rad[1] == a2
    assert sim.arm_angles_rad[0] == pytest.approx(0.0, abs=1e-9)
    assert sim.arm_angles_rad[2] == pytest.approx(math.pi / 2, abs=1e-9)
    faults.inject(make_fault(102, 0, 2), sim.time_s, "test")
    sim.advance(1000)
    assert sim.arm_angles_rad[1] == pytest.approx(math.pi / 2, abs=1e-9)


def test_servo_slow_moves_at_the_configured_fraction(airframe):
    sim = _sim(airframe, "H")
    faults = SitlFaults(sim, FaultConfig(servo_slow_fraction=0.05), (), np.random.default_rng(1), lambda s: None)
    faults.inject(make_fault(102, 5, 0), 0.0, "test")
    sim.apply(ActuatorCommand(0, np.zeros(3), 0.0, formation_angles(airframe, "T"), False))
    sim.advance(1000)
    # 1 s at 5 % of 450 deg/s = 22.5 deg (minus the 30 ms lag tail: 0.7 deg)
    moved = math.degrees(sim.arm_angles_rad[1])
    assert moved == pytest.approx(22.5 - 22.5 * airframe.servo_time_constant_s, abs=0.2)
    assert sim.arm_angles_rad[0] == 0.0   # arm 1 is commanded to stay at 0


def test_no_fault_leaves_the_plant_bit_identical(airframe):
    a, b = _sim(airframe), _sim(airframe)
    faults = SitlFaults(b, FaultConfig(), (), np.random.default_rng(1), lambda s: None)
    faults.inject(make_fault(101, 1, 3), 0.0, "test")
    faults.inject(make_fault(101, 0, 0), 0.0, "test")   # OK clears all motors
    faults.inject(make_fault(102, 5, 1), 0.0, "test")
    faults.inject(make_fault(102, 0, 1), 0.0, "test")
    cmd = ActuatorCommand(0, np.array([0.01, 0.0, -0.01]), 10.5, formation_angles(airframe, "T"), True)
    for s in (a, b):
        s.apply(cmd)
        s.advance(500)
    assert a.state == b.state and a.arm_angles_rad == b.arm_angles_rad
    assert len(faults.events) == 4


# -- sensor faults ---------------------------------------------------------------------------
ACC, GYR, MAG, BARO = (0.1, -0.2, -9.8), (0.01, 0.02, -0.03), (0.21, 0.01, 0.43), (1000.0, 110.0)


def test_sensor_faults_off_stuck_garbage_wrong():
    sf = SensorFaults(np.random.default_rng(2))
    assert sf.apply(ACC, GYR, MAG, BARO) == (ACC, GYR, MAG, BARO)
    sf.set(FailureUnit.SENSOR_GYRO, FailureType.OFF)
    sf.set(FailureUnit.SENSOR_ACCEL, FailureType.STUCK)
    sf.set(FailureUnit.SENSOR_MAG, FailureType.WRONG)
    sf.set(FailureUnit.SENSOR_BARO, FailureType.WRONG)
    acc, gyr, mag, baro = sf.apply(ACC, GYR, MAG, BARO)
    assert gyr is None and acc == ACC
    assert mag == (0.01, -0.21, 0.43)   # turned 90 deg about z: (y, -x, z)
    assert baro[0] == 1000.0 + WRONG_BARO_OFFSET_HPA
    # the altitude is recomputed from the wrong pressure: 12 hPa more reads ~100 m lower
    assert baro[1] == pytest.approx(pressure_altitude_m(1012.0), rel=1e-12)
    assert pressure_altitude_m(1000.0) - baro[1] == pytest.approx(100.0, abs=5.0)
    # STUCK repeats the first faulty reading, whatever the truth does
    assert sf.apply((5.0, 5.0, 5.0), GYR, MAG, BARO)[0] == ACC
    sf.set(FailureUnit.SENSOR_GYRO, FailureType.GARBAGE)
    g = np.array([sf.apply(ACC, GYR, MAG, BARO)[1] for _ in range(2000)])
    # uniform on +-34.9 rad/s: std = 34.9/sqrt(3) = 20.1 (2 % over 6000 draws)
    assert np.abs(g).max() <= GARBAGE_GYRO_RAD_S and g.std() == pytest.approx(GARBAGE_GYRO_RAD_S / math.sqrt(3), rel=0.03)
    for u in (FailureUnit.SENSOR_GYRO, FailureUnit.SENSOR_ACCEL, FailureUnit.SENSOR_MAG, FailureUnit.SENSOR_BARO):
        sf.set(u, FailureType.OK)
    assert not sf.active and sf.apply(ACC, GYR, MAG, BARO) == (ACC, GYR, MAG, BARO)


def test_scheduled_faults_fire_at_their_time_with_one_log_line(airframe):
    from foldquad_core.scenario import ScheduledFault
    sim = _sim(airframe)
    lines = []
    faults = SitlFaults(sim, FaultConfig(), (ScheduledFault(0.5, make_fault(101, 1, 4)),),
                        np.random.default_rng(1), lines.append)
    faults.due(0.49)
    assert not sim.motor_failed[3] and not lines
    faults.due(0.5)
    assert sim.motor_failed == [False, False, False, True]
    assert lines == ["fault: motor 4 off at t=0.50 s (scenario)"]


# -- scenario faults: ------------------------------------------------------------------------
_BASE = {"name": "t", "duration_s": 20.0, "waypoints": [{"position_ned_m": [0, 0, -2]}]}


def test_scenario_faults_are_parsed_and_sorted():
    sc = scenario_from_section(Section({**_BASE, "faults": [
        {"time_s": 12.0, "unit": "motor", "type": "off", "instance": 2},
        {"time_s": 3.0, "unit": "servo", "type": "stuck", "instance": 1},
        {"time_s": 5.0, "unit": "baro", "type": "garbage"}]}, "s.yaml"), ("X", "H", "Y", "T"))
    assert [(f.time_s, f.fault.describe()) for f in sc.faults] == [
        (3.0, "servo 1 stuck"), (5.0, "baro garbage"), (12.0, "motor 2 off")]


@pytest.mark.parametrize("entry, key", [
    ({"time_s": 1.0, "unit": "gps", "type": "off"}, "faults[0].unit"),
    ({"time_s": 1.0, "unit": "motor", "type": "stuck", "instance": 1}, "faults[0].type"),
    ({"time_s": 1.0, "unit": "motor", "type": "off", "instance": 7}, "faults[0].instance"),
    ({"time_s": 25.0, "unit": "motor", "type": "off"}, "faults[0].time_s"),
    ({"time_s": 1.0, "unit": "mavlink_signal", "type": "off"}, "faults[0].unit"),
    ({"time_s": 1.0, "unit": "motor", "type": "off", "when": 3}, "faults[0].when"),
    ({"unit": "motor", "type": "off"}, "faults[0].time_s"),
])
def test_scenario_fault_errors_name_the_key(entry, key):
    with pytest.raises(ConfigError) as e:
        scenario_from_section(Section({**_BASE, "faults": [entry]}, "s.yaml"), ("X", "H", "Y", "T"))
    assert key in str(e.value) and "\n" not in str(e.value)
