"""Failsafes (docs/failsafes.md): the battery model, the failsafe state machines, and the
reactions flown in process on the real SITL and controller classes (no sockets).

The in-process vehicle (:class:`InProcessVehicle`) runs :class:`SitlServer` (plant, battery,
ESCs, HIL messages) and :class:`FcProcess` with a :class:`Commander` (the controller process
without its ground-station link) in lockstep through ``SitlServer.lockstep_tick`` (the SITL's own
tick, without the socket), so a test can drop a message type (a stale estimate) or change a
parameter between ticks.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pytest

from foldquad_core.airframe import GRAVITY_M_S2, formation_angles, load_airframe
from foldquad_core.geometry import hover_thrusts_n
from foldquad_core.hil import codec as hc
from foldquad_core.hil.link_config import load_link_config
from foldquad_core.messages import BatteryStatus
from foldquad_core.scenario import load_scenario
from foldquad_sitl.battery import (Battery, BatteryConfig, electrical_power_w, hover_endurance_s,
                                   open_circuit_voltage_v, pack_current_a, rotor_induced_power_w)
from foldquad_sitl.sitl_process import SITL_COLUMNS, SitlServer, load_sitl_config
from firmware_model.control.blind_descent import BlindDescent, descent_thrust_n, propagate_quaternion
from firmware_model.control.flight_controller import ControllerTuning, FlightController, with_bus_delay
from firmware_model.fc_process import FcProcess
from firmware_model.mission.commander import Commander, LandedState, MavResult, Mode
from firmware_model.mission.commander_settings import CommanderConfig
from firmware_model.mission.failsafe import (BatteryLevel, BatteryMonitor, FailsafeAction, FailsafeConfig,
                                             GeofenceMonitor, SensorWatchdog, battery_level, clamp_to_geofence,
                                             geofence_violation, low_battery_action)
from firmware_model.mission.scenario_driver import ScenarioDriver
from firmware_model.mission.settings import load_mission_settings

mav = hc.mavlink2


# ======================================================================================
# Battery physics
# ======================================================================================
def test_rotor_power_is_momentum_theory_by_hand():
    # GIVEN a 5-inch rotor (r = 0.0635 m), FM 0.65, 2.45 N of thrust
    # THEN P = T^1.5 / (FM sqrt(2 rho pi r^2)) = 3.835 / (0.65 * 0.17619) = 33.49 W
    p = rotor_induced_power_w(2.45, 0.0635, 0.65)
    assert p == pytest.approx(2.45 ** 1.5 / (0.65 * math.sqrt(2 * 1.225 * math.pi * 0.0635 ** 2)), rel=1e-12)
    assert p == pytest.approx(33.49, abs=0.01)
    assert rotor_induced_power_w(0.0, 0.0635, 0.65) == 0.0
    assert rotor_induced_power_w(-1.0, 0.0635, 0.65) == 0.0   # a rotor cannot push: no power either


def test_t_formation_split_costs_more_than_x_at_equal_weight():
    c = BatteryConfig()
    x = electrical_power_w([2.45] * 4, c)
    t = electrical_power_w([3.5, 1.4, 1.4, 3.5], c)
    mech_ratio = (2 * 3.5 ** 1.5 + 2 * 1.4 ** 1.5) / (4 * 2.45 ** 1.5)
    assert mech_ratio == pytest.approx(1.0697, abs=1e-4)           # NOTES.md: "7 % higher"
    # the avionics' 2 W are the same in both: the rotor part carries the whole ratio
    assert (t - c.avionics_power_w) / (x - c.avionics_power_w) == pytest.approx(mech_ratio, rel=1e-12)
    assert hover_endurance_s([3.5, 1.4, 1.4, 3.5], c) < hover_endurance_s([2.45] * 4, c)


def test_pack_current_solves_v_i_equals_p():
    e, r, p = 12.0, 0.05, 170.0
    i = pack_current_a(p, e, r)
    assert (e - i * r) * i == pytest.approx(p, rel=1e-12)
    assert i == pytest.approx(15.12, abs=0.01)   # (12 - sqrt(144 - 4 * 0.05 * 170)) / 0.1
    assert pack_current_a(p, e, 0.0) == pytest.approx(p / e)
    assert pack_current_a(e * e / (4 * r) + 1.0, e, r) is None       # more than the pack can give


def test_open_circuit_voltage_curve_ends_and_clamps():
    assert open_circuit_voltage_v(1.0, 3) == pytest.approx(12.6)
    assert open_circuit_voltage_v(0.0, 3) == pytest.approx(9.81)
    assert open_circuit_voltage_v(1.5, 3) == open_circuit_voltage_v(1.0, 3)
    assert open_circuit_voltage_v(-1.0, 3) == open_circuit_voltage_v(0.0, 3)
    socs = np.linspace(0, 1, 101)
    assert np.all(np.diff([open_circuit_voltage_v(s, 3) for s in socs]) > 0)   # monotonic


def test_battery_counts_charge_and_depletes_at_the_cut_off():
    c = BatteryConfig(capacity_mah=100.0)
    b = Battery(c)
    b.update([2.45] * 4, True, 1.0)
    # 169 W at ~12.5 V loaded: ~13.6 A for 1 s = 3.77 mAh
    assert b.current_a == pytest.approx(electrical_power_w([2.45] * 4, c) / b.voltage_v, rel=1e-9)
    assert b.consumed_mah == pytest.approx(b.current_a / 3.6, rel=1e-9)
    assert b.voltage_v == pytest.approx(open_circuit_voltage_v(1.0, 3) - b.current_a * c.internal_resistance_ohm)
    n = 1
    while not b.depleted:
        b.update([2.45] * 4, True, 1.0)
        n += 1
    # 45 mOhm: the loaded voltage stays above the 9.0 V cut-off down to 0 % (9.81 V - 0.7 V)
    assert b.state_of_charge == 0.0 and b.voltage_v > 9.0
    assert 22 <= n <= 27      # 100 mAh at 13.6..15.8 A (the current rises as the voltage falls)
    b.update([2.45] * 4, True, 1.0)
    assert b.current_a == 0.0  # depleted: nothing more is drawn
    # a tired pack (0.15 Ohm) reaches the cut-off first, with charge left
    b = Battery(dataclasses.replace(c, internal_resistance_ohm=0.15))
    while not b.depleted:
        b.update([2.45] * 4, True, 1.0)
    assert b.state_of_charge > 0.05 and b.voltage_v < 9.0


def test_disarmed_draws_only_the_avionics():
    c = BatteryConfig()
    assert electrical_power_w([3.0] * 4, c, armed=False) == c.avionics_power_w


@pytest.mark.parametrize("field,value", [("cells", 0), ("capacity_mah", 0.0), ("figure_of_merit", 1.5),
                                         ("initial_charge", 0.0), ("drive_efficiency", float("nan"))])
def test_battery_config_rejects_bad_values(field, value):
    with pytest.raises(ValueError, match=field):
        BatteryConfig(**{field: value})


def test_battery_status_round_trip_on_the_hil_link():
    s = BatteryStatus(1_230_000, 11.87, 14.26, 123.4, 5400.0, 0.8765, 3)
    m = hc.encode_battery_status(s, charge_state=mav.MAV_BATTERY_CHARGE_STATE_LOW, time_remaining_s=412.0)
    assert list(m.voltages[:3]) == [3957, 3957, 3957] and m.voltages[3] == 65535
    assert m.current_battery == 1426 and m.current_consumed == 123 and m.battery_remaining == 88
    assert m.time_remaining == 412 and m.charge_state == mav.MAV_BATTERY_CHARGE_STATE_LOW
    buf = m.pack(mav.MAVLink(None, 1, 25))
    back = mav.MAVLink(None).parse_char(buf)
    d = hc.decode_battery_status(back, 1_230_000)
    assert d.cells == 3
    assert d.voltage_v == pytest.approx(11.871, abs=1e-9)   # 3 x 3957 mV: 1 mV per cell resolution
    assert d.current_a == pytest.approx(14.26) and d.remaining == pytest.approx(0.88)


def test_battery_status_bad_input():
    with pytest.raises(ValueError, match="finite"):
        hc.encode_battery_status(BatteryStatus(0, float("nan"), 1.0, 0.0, 0.0, 0.5, 3))
    with pytest.raises(ValueError, match="cells"):
        hc.encode_battery_status(BatteryStatus(0, 12.0, 1.0, 0.0, 0.0, 0.5, 15))
    m = hc.encode_battery_status(BatteryStatus(0, 12.0, 1.0, 0.0, 0.0, 0.5, 3))
    m.voltages = [65535] * 10
    with pytest.raises(hc.HilDecodeError, match="no cell voltage"):
        hc.decode_battery_status(m, 0)
    m = hc.encode_battery_status(BatteryStatus(0, 12.0, 1.0, 0.0, 0.0, 0.5, 3))
    m.battery_remaining = -1
    with pytest.raises(hc.HilDecodeError, match="remaining"):
        hc.decode_battery_status(m, 0)


# ======================================================================================
# Failsafe state machines
# ======================================================================================
def test_battery_levels_and_px4_low_battery_actions():
    c = FailsafeConfig()
    assert [battery_level(r, c) for r in (0.5, 0.15, 0.07, 0.05, 0.0, math.nan)] == [
        BatteryLevel.OK, BatteryLevel.LOW, BatteryLevel.CRITICAL, BatteryLevel.EMERGENCY, BatteryLevel.EMERGENCY,
        BatteryLevel.OK]
    A = FailsafeAction
    assert [low_battery_action(lv, 0) for lv in BatteryLevel] == [A.NONE, A.WARN, A.WARN, A.WARN]
    assert [low_battery_action(lv, 2) for lv in BatteryLevel] == [A.NONE, A.WARN, A.LAND, A.LAND]
    assert [low_battery_action(lv, 3) for lv in BatteryLevel] == [A.NONE, A.WARN, A.RTL, A.LAND]
    mon = BatteryMonitor()
    assert [mon.update(r, c) for r in (0.5, 0.14, 0.2, 0.14, 0.06, 0.04, 0.9)] == [
        None, BatteryLevel.LOW, None, None, BatteryLevel.CRITICAL, BatteryLevel.EMERGENCY, None]   # latched


@pytest.mark.parametrize("kw,match", [({"nav_dll_act": 4}, "NAV_DLL_ACT"), ({"gf_action": 6}, "GF_ACTION"),
                                      ({"com_low_bat_act": 1}, "COM_LOW_BAT_ACT"),
                                      ({"bat_crit_thr": 0.2}, r"BAT_LOW_THR > BAT_CRIT_THR"),
                                      ({"gf_max_hor_dist_m": -1.0}, "gf_max_hor_dist_m"),
                                      ({"sensor_timeout_ms": float("inf")}, "sensor_timeout_ms")])
def test_failsafe_config_rejects_non_px4_values(kw, match):
    with pytest.raises(ValueError, match="(?i)" + match):   # a ConfigError naming the field
        FailsafeConfig(**kw)


def test_geofence_cylinder_violation_clamp_and_monitor():
    c = FailsafeConfig(gf_max_hor_dist_m=10.0, gf_max_ver_dist_m=5.0)
    assert geofence_violation((6.0, 8.0, -5.0), c) == ""                     # exactly on the edge: inside
    assert "GF_MAX_HOR_DIST" in geofence_violation((6.0, 8.01, -1.0), c)
    assert "GF_MAX_VER_DIST" in geofence_violation((0.0, 0.0, -5.01), c)
    assert geofence_violation((1e5, 0.0, -1e5), FailsafeConfig(gf_max_hor_dist_m=0.0, gf_max_ver_dist_m=0.0)) == ""
    p, moved = clamp_to_geofence((30.0, 40.0, -7.0), c)
    assert moved and p == pytest.approx((6.0, 8.0, -5.0))
    assert clamp_to_geofence((1.0, 2.0, -3.0), c) == ((1.0, 2.0, -3.0), False)
    mon = GeofenceMonitor()
    seq = [(0, 0, -1), (11, 0, -1), (12, 0, -1), (9, 0, -1), (0, 0, -6), (math.nan, 0, 0)]
    out = [bool(mon.update(p, c)) for p in seq]
    assert out == [False, True, False, False, True, False]   # once per breach, re-armed inside


def test_sensor_watchdog_times_out_on_simulation_time():
    c = FailsafeConfig(sensor_timeout_ms=200.0)
    w = SensorWatchdog()
    assert w.update(0, False, False, c) == ""                 # never had one: nothing flies on it
    assert w.update(10_000, True, True, c) == ""
    # no new estimate after 10 ms: 200 ms of silence are tolerated, 210 ms are not
    assert [w.update(t, False, True, c) for t in (20_000, 210_000, 220_000, 230_000)] == ["", "", "lost", ""]
    assert w.stale
    assert w.update(240_000, True, True, c) == "regained" and not w.stale
    assert w.update(250_000, True, False, c) == ""            # a new but non-finite estimate is not fresh ...
    assert w.update(460_000, True, False, c) == "lost"        # ... and times out the same way


def test_quaternion_propagation_integrates_a_constant_rate():
    q = (1.0, 0.0, 0.0, 0.0)
    for _ in range(100):
        q = propagate_quaternion(q, (0.5, 0.0, 0.0), 0.01)   # 0.5 rad/s roll for 1 s
    assert 2 * math.atan2(q[1], q[0]) == pytest.approx(0.5, abs=1e-12)


def test_descent_thrust_tracks_the_descent_speed():
    from firmware_model.control.blind_descent import BlindDescentTuning
    t = BlindDescentTuning()
    w = 1.0 * GRAVITY_M_S2
    assert descent_thrust_n(1.0, t.descent_speed_m_s, 0.0, 0.0, t, 24.0) == pytest.approx(w)   # on speed: weight
    assert descent_thrust_n(1.0, 0.0, 0.0, 0.0, t, 24.0) == pytest.approx(w - 1.0)            # too slow: less
    assert descent_thrust_n(1.0, 5.0, 0.0, 0.0, t, 24.0) == pytest.approx(w + 2.0)            # bounded at 2 m/s^2
    assert descent_thrust_n(1.0, 0.5, 0.3, 0.0, t, 24.0) == pytest.approx(w / math.cos(0.3))


def test_blind_descent_touchdown_needs_a_descent_first():
    b = BlindDescent((1.0, 0.0, 0.0, 0.0), 0.0, 2.0)
    g = GRAVITY_M_S2
    # resting level for 3 s at 2 m: never descending, so no touchdown
    for k in range(300):
        b.update(k * 10_000, (0.0, 0.0, 0.0), (0.0, 0.0, -g), 2.0)
    assert not b.touchdown
    # descend at 0.5 m/s for 2 s, then stop on the ground
    alt = 2.0
    for k in range(300, 500):
        alt -= 0.005
        b.update(k * 10_000, (0.0, 0.0, 0.0), (0.0, 0.0, -g), alt)
    assert b.descending and not b.touchdown
    for k in range(500, 900):
        b.update(k * 10_000, (0.0, 0.0, 0.0), (0.0, 0.0, -g), alt)
        if b.touchdown:
            break
    # the filter needs ~0.8 s to see the stop, then 1 s under 0.1 m/s
    assert 1.0 <= (k - 500) * 0.01 <= 2.5


# ======================================================================================
# In process: the SITL and the controller process classes, ticked by hand
# ======================================================================================
class InProcessVehicle:
    """SitlServer + FcProcess(Commander) in lockstep without sockets (see the module docstring)."""

    def __init__(self, duration_s: float = 40.0, battery: dict | None = None, failsafe: dict | None = None,
                 seed: int = 7, failure_config=None, controller: str | None = None, true_airframe=None,
                 wall_clock=None, **sitl_options) -> None:
        link, root = load_link_config()
        cfg = load_sitl_config(root, link)
        if battery:
            cfg = dataclasses.replace(cfg, battery=dataclasses.replace(cfg.battery, **battery))
        af = load_airframe()
        scenario = dataclasses.replace(load_scenario("hover", af.formation_names), duration_s=duration_s)
        self.sitl_log: list[str] = []
        self.fc_log: list[str] = []
        # true_airframe: the plant flies it, the SITL's mixer and the controller keep the nominal one
        self.sitl = SitlServer(link, cfg, scenario, true_airframe or af, seed, log=self.sitl_log.append,
                               mixer_airframe=af if true_airframe is not None else None, **sitl_options)
        # the emulated bus latencies are told to the controller, as foldquad-fc does with a --target
        # profile (its delay compensation predicts over them: MPC_DELAY_MS)
        sensor = sitl_options.get("sensor_latency")
        bus_ms = (sensor.mean_ms if sensor is not None else 0.0) + (sitl_options.get("latency_ms") or 0.0)
        tuning = ControllerTuning.load(controller=controller)
        if tuning.controller.name == "default":    # the preset with delay compensation (paper and pid have none)
            tuning = with_bus_delay(tuning, bus_ms)
        ctrl = FlightController(af, tuning, link.hil_rate_hz, af.formation_names[0],
                                failure_config=failure_config)
        cc = CommanderConfig()
        if failsafe:
            cc = dataclasses.replace(cc, failsafe=dataclasses.replace(cc.failsafe, **failsafe))
        # wall_clock: the commander's wall clock (offboard and operator timeouts); a callable of this
        # vehicle, e.g. ``lambda v: v.t`` for wall time = simulated time
        wall = time.monotonic if wall_clock is None else (lambda: wall_clock(self))
        self.com = Commander(ctrl, load_mission_settings().home, cc, af.formation_names, wall_clock=wall,
                             log=self.fc_log.append)
        self.fc = FcProcess(ctrl, self.com, link.scaling, tick_us=link.tick_us)
        self.k = 0
        self.drop: set[int] = set()
        self.texts: list[str] = []

    @property
    def t(self) -> float:
        return self.k * self.sitl.tick_us * 1e-6

    def step(self) -> None:
        self.sitl.lockstep_tick(
            lambda msgs: self.fc.handle([m for m in msgs if type(m).id not in self.drop], time.perf_counter()))
        self.texts += [e.text for e in self.com.drain_events() if e.text]
        self.k += 1

    def run_until(self, t_s: float, cond=None) -> bool:
        while self.t < t_s - 1e-9:
            self.step()
            if cond is not None and cond():
                return True
        return False

    def take_off(self, altitude_m: float = 2.0, until_s: float = 8.0) -> None:
        self.run_until(0.5)
        assert self.com.takeoff(altitude_m).ok and self.com.arm(True).ok
        self.run_until(until_s)
        assert abs(self.position[2] + altitude_m) < 0.05

    @property
    def position(self) -> np.ndarray:
        return np.array(self.sitl.sim.truth_tuple()[1])

    @property
    def velocity(self) -> np.ndarray:
        return np.array(self.sitl.sim.truth_tuple()[2])

    def events(self, name: str) -> list[dict]:
        return [e for e in self.com.failsafe_events if e["event"] == name]


def test_stale_estimate_blind_descent_lands_and_disarms():
    v = InProcessVehicle(30.0)
    v.take_off(2.0)
    # WHEN the state estimate (ODOMETRY) stops arriving, IMU and baro still do
    v.drop.add(mav.MAVLINK_MSG_ID_ODOMETRY)
    t_loss = v.t
    vz_max = 0.0
    drift = 0.0
    touchdown_speed = None
    states = set()
    while v.t < t_loss + 15.0 and v.com.armed:
        vz_before = v.velocity[2]
        v.step()
        if v.com.blind_descent:
            states.add(v.com.landed_state)
        vz_max = max(vz_max, v.velocity[2])
        drift = max(drift, float(np.hypot(*v.position[:2])))
        if touchdown_speed is None and vz_before > 0.1 and v.position[2] > -1e-6:   # the descent hit the ground
            touchdown_speed = vz_before
    # THEN: the failsafe fires after sensor_timeout_ms (200 ms, +1 tick of detection)
    (ev,) = v.events("sensors_stale")
    assert ev["t_s"] - t_loss == pytest.approx(0.2, abs=0.011)
    assert any("failsafe: sensors stale" in t for t in v.texts)
    assert any(line.startswith("failsafe: sensors_stale at t=") for line in v.fc_log)
    # ... it descends at the blind descent speed (0.5 m/s; overshoot of the speed loop < 0.15 m/s) ...
    assert 0.4 < vz_max < 0.65
    # ... lands within 0.3 m of where it was (the gyro-only attitude drifts by the gyro bias) ...
    assert drift < 0.3
    # ... touches down slower than 0.65 m/s and disarms on touchdown, within 8 s of the loss
    assert not v.com.armed and v.sitl.sim.on_ground
    (td,) = v.events("blind_touchdown")
    assert td["t_s"] - t_loss < 8.0
    assert v.fc.counters["blind_ticks"] > 300
    assert states == {LandedState.LANDING} and v.com.mode is Mode.LAND   # EXTENDED_SYS_STATE says landing
    assert touchdown_speed is not None and touchdown_speed < 0.65
    print(f"blind descent: failsafe {ev['t_s'] - t_loss:.3f} s after the loss, max descent {vz_max:.3f} m/s, "
          f"drift {drift:.3f} m, touchdown {touchdown_speed:.3f} m/s, disarmed {td['t_s'] - t_loss:.2f} s after")


def test_late_stamped_estimates_of_the_sensor_latency_emulation_are_not_stale():
    from foldquad_core.targets import LatencySpec
    # GIVEN 30 ms of sensor latency: every estimate is stamped 30 ms before its tick, but
    # a new one arrives every tick — fresh; so is a 300 ms latency, longer than the timeout.
    # The motor failure detector is on (its default): it compares the delayed thrust feedback
    # with the expectation at the feedback's sample time, so neither latency looks like a
    # failed motor (it used to terminate at t = 0.61 s with 300 ms)
    for ms in (30.0, 300.0):
        # 300 ms is beyond what the default controller's delay compensation can be told (MPC_DELAY_MS
        # at most 200 ms): that flight is the paper's cascade, which rides it out (measured below)
        v = InProcessVehicle(12.0, sensor_latency=LatencySpec(ms, 0.0), controller="paper" if ms > 200 else None)
        assert v.fc.ctrl.failure_config.motor_check_enabled == 1
        if ms == 300.0:
            # 300 ms of latency flips the vehicle in the climb (measured: roll -135 deg held
            # 0.3 s at t = 5.5 s; it recovers by 12 s): PX4's attitude check (FD_FAIL_R/P,
            # tests/test_attitude_failure.py) rightly terminates that flight. This test is
            # about the stale-estimate watchdog and the motor detector, so it turns it off.
            cfg = dataclasses.replace(v.fc.ctrl.failure_config, fail_roll_deg=0, fail_pitch_deg=0)
            v.fc.ctrl.failure_config = v.fc.ctrl.motor_detector.config = cfg
            v.fc.ctrl.attitude_detector.config = cfg
        v.run_until(0.5)
        assert v.com.takeoff(2.0).ok and v.com.arm(True).ok
        v.run_until(12.0 - 0.01)             # (300 ms of latency makes the climb overshoot: not asserted)
        assert v.com.armed and v.position[2] < -1.0
        assert v.fc.counters["stale_inputs"] > 1000 and v.fc.counters["blind_ticks"] == 0
        assert not v.com.failsafe_events and not v.com.failsafe.sensor_watchdog.stale
        det = v.fc.ctrl.motor_detector.counters
        assert v.fc.ctrl.failure_notices == [] and v.fc.ctrl.failed_motors == ()
        # every sample after the first latency of the flight was judged, none twice
        assert det["samples_judged"] > 1000 and det["samples_repeated"] == 0 and det["stream_gaps"] == 0


def _fly_on_low_battery(failsafe: dict | None = None) -> InProcessVehicle:
    # GIVEN a pack at 12 % (under BAT_LOW_THR 15 %, above BAT_CRIT_THR 7 %), COM_LOW_BAT_ACT = 3,
    # and the vehicle hovering 3 m from home
    v = InProcessVehicle(70.0, battery={"initial_charge": 0.12}, failsafe=failsafe)
    v.run_until(0.5)
    assert v.com.battery is not None and v.com.battery.remaining == pytest.approx(0.12, abs=0.006)
    (low,) = v.events("battery_low")          # a warning on the ground, no action
    assert low["action"] == "warn" and low["t_s"] < 0.2
    v.take_off(2.0, until_s=8.0)
    assert v.com.reposition(3.0, 0.0, -2.0).ok
    v.run_until(65.0, lambda: not v.com.armed)
    (crit,) = v.events("battery_critical")
    assert crit["t_s"] > 15.0     # 12 % -> 7 % at ~15.5 A: ~25 s of flight
    # it landed and disarmed before the ESC cut-off
    assert not v.com.armed and v.sitl.sim.on_ground
    assert not v.sitl.battery.depleted and not v.sitl.failsafe_events
    return v


def test_low_battery_returns_home_at_critical_and_lands():
    v = _fly_on_low_battery()
    (crit,) = v.events("battery_critical")
    assert crit["action"] == "rtl"
    assert float(np.hypot(*v.position[:2])) < 0.2             # returned home and landed there
    # PX4's 7 % -> 5 % is ~10 s of hover on this 2200 mAh pack; the return took less, the
    # emergency level (if reached during the descent) only confirms the landing
    for e in v.events("battery_emergency"):
        assert e["action"] == "land" and e["t_s"] - crit["t_s"] > 8.0
    assert v.sitl.battery.state_of_charge > 0.03


def test_low_battery_action_2_lands_where_it_is_at_critical():
    v = _fly_on_low_battery({"com_low_bat_act": 2})
    (crit,) = v.events("battery_critical")
    assert crit["action"] == "land"
    assert float(np.hypot(*v.position[:2])) == pytest.approx(3.0, abs=0.15)   # landed below the hover point


def test_depleted_battery_cuts_the_motors_in_the_sitl():
    # GIVEN warnings only (COM_LOW_BAT_ACT 0) and a pack at 8 % (armable): the vehicle hovers on
    v = InProcessVehicle(70.0, battery={"initial_charge": 0.08}, failsafe={"com_low_bat_act": 0})
    v.take_off(2.0, until_s=8.0)
    v.run_until(65.0, lambda: bool(v.sitl.failsafe_events))
    (ev,) = v.sitl.failsafe_events
    assert ev["event"] == "battery_depleted"
    assert any(line.startswith("failsafe: battery_depleted at t=") for line in v.sitl_log)
    t_cut = v.t
    v.run_until(t_cut + 0.2)
    # the ESCs hold the motors off: 0.2 s = 8 motor time constants, thrust < 0.1 % of hover
    assert max(v.sitl.sim.motor_thrust_n) < 2.45 * 1e-3
    assert v.sitl.last_row[SITL_COLUMNS.index("motors_cut")] == 1.0


def test_geofence_breach_of_the_flown_position_triggers_gf_action_within_a_tick():
    v = InProcessVehicle(60.0, failsafe={"gf_action": 3})   # 3 = return
    v.take_off(2.0)
    assert v.com.reposition(3.0, 0.0, -2.0).ok
    v.run_until(16.0)
    # a target outside the fence is refused
    c = dataclasses.replace(v.com.config, failsafe=dataclasses.replace(v.com.config.failsafe, gf_max_hor_dist_m=5.0))
    v.com.update_config(c)
    r = v.com.reposition(6.0, 0.0, -2.0)
    assert r.result is MavResult.DENIED and "geofence" in r.reason
    # WHEN the fence shrinks under the vehicle (2 m), the flown position is outside
    c = dataclasses.replace(v.com.config, failsafe=dataclasses.replace(v.com.config.failsafe, gf_max_hor_dist_m=2.0))
    v.com.update_config(c)
    t_change = v.t
    v.run_until(60.0, lambda: not v.com.armed)
    (ev,) = v.events("geofence_breach")
    assert ev["t_s"] - t_change <= 0.011          # the next tick: well inside the 1 s asked for
    assert ev["action"] == "rtl" and "GF_MAX_HOR_DIST" in ev["detail"]
    assert not v.com.armed and float(np.hypot(*v.position[:2])) < 0.2   # returned and landed


def test_offboard_setpoint_outside_the_fence_is_clamped_with_a_statustext():
    v = InProcessVehicle(30.0, failsafe={"gf_max_hor_dist_m": 3.0})
    v.take_off(2.0)
    v.com.offboard_setpoint(np.array([10.0, 0.0, -2.0]), None)
    assert v.com.set_mode(Mode.OFFBOARD).ok
    for _ in range(800):                      # the stream goes on (offboard loss timeout is wall time)
        v.com.offboard_setpoint(np.array([10.0, 0.0, -2.0]), None)
        v.step()
    assert v.position[0] == pytest.approx(3.0, abs=0.1)    # stopped at the fence
    assert sum("outside the geofence" in t and "clamped" in t for t in v.texts) == 1   # once, not per setpoint
    assert not v.events("geofence_breach")


def test_auto_disarm_after_landing_and_disarm_in_flight_needs_force():
    v = InProcessVehicle(40.0)
    v.take_off(2.0)
    r = v.com.arm(False)
    assert r.result is MavResult.DENIED and "21196" in r.reason and v.com.armed
    # a reposition to the ground is not a LAND: COM_DISARM_LAND disarms 2 s after the detector says landed
    v.com.offboard_setpoint(np.array([0.0, 0.0, 0.3]), None)
    assert v.com.set_mode(Mode.OFFBOARD).ok
    t0 = v.t
    landed_at = None
    while v.t < t0 + 20 and v.com.armed:
        v.com.offboard_setpoint(np.array([0.0, 0.0, 0.3]), None)
        v.step()
        if landed_at is None and v.com.detector.landed:
            landed_at = v.t
    (ev,) = v.events("auto_disarm")
    assert not v.com.armed
    assert ev["t_s"] - landed_at == pytest.approx(2.0, abs=0.011)
    assert v.com.arm(True).ok       # a landed, disarmed vehicle arms again


def test_armed_and_never_flown_disarms_after_com_disarm_prflt():
    # PX4's COM_DISARM_PRFLT (10 s): armed on the ground in hold, no take-off -> disarmed 10 s after
    # arming, to one 10 ms tick (the arming time is the first check after the ARM command); the
    # operator's clock here runs with the simulation (real time)
    v = InProcessVehicle(40.0, wall_clock=lambda v: v.t)
    v.run_until(0.5)
    assert v.com.arm(True).ok
    t_arm = v.t
    v.run_until(t_arm + 12.0, lambda: not v.com.armed)
    (ev,) = v.events("preflight_disarm")
    assert not v.com.armed
    assert ev["t_s"] - t_arm == pytest.approx(10.0, abs=0.011)
    assert any("no take-off 10 s after arming (COM_DISARM_PRFLT)" in t for t in v.texts)
    assert "disarmed: no take-off" in v.texts and "landed, disarmed" not in v.texts   # it never flew
    assert not v.events("auto_disarm")          # COM_DISARM_LAND is for after a flight
    assert v.com.arm(True).ok                   # and the vehicle arms again, with the timer restarted
    t_arm2 = v.t
    # a take-off 8 s after arming: airborne before the timeout, so the vehicle stays armed
    v.run_until(t_arm2 + 8.0)
    assert v.com.takeoff(2.0).ok
    v.run_until(t_arm2 + 16.0)
    assert v.com.armed and abs(v.position[2] + 2.0) < 0.05
    assert len(v.events("preflight_disarm")) == 1


def test_com_disarm_prflt_waits_on_the_operators_clock_too():
    # a simulation 4x faster than the ground station's clock (--speed 4): COM_DISARM_PRFLT 2 s
    # disarms after 2 s of the operator's time (8 s simulated), not after 2 simulated seconds (a
    # script's arm-then-take-off waits for a 1 Hz wall-time heartbeat in between), to one tick
    v = InProcessVehicle(20.0, failsafe={"com_disarm_prflt_s": 2.0}, wall_clock=lambda v: v.t / 4.0)
    v.run_until(0.5)
    assert v.com.arm(True).ok
    t_arm = v.t
    v.run_until(t_arm + 4.0)
    assert v.com.armed                          # 4 simulated s, 1 s of the operator's
    v.run_until(t_arm + 12.0, lambda: not v.com.armed)
    (ev,) = v.events("preflight_disarm")
    assert ev["t_s"] - t_arm == pytest.approx(8.0, abs=0.011 * 4)


def test_com_disarm_prflt_off_keeps_an_armed_vehicle_on_the_ground():
    # <= 0 turns it off (PX4: negative); 15 s armed on the ground stay armed
    v = InProcessVehicle(20.0, failsafe={"com_disarm_prflt_s": -1.0})
    v.run_until(0.5)
    assert v.com.arm(True).ok
    v.run_until(15.5)
    assert v.com.armed and not v.events("preflight_disarm")


def test_formation_hover_thrusts_give_the_endurance_order():
    af = load_airframe()
    c = BatteryConfig()
    e = {f.name: hover_endurance_s(hover_thrusts_n(formation_angles(af, f.name), af), c, 1.0)
         for f in af.formations}
    assert e["T"] < e["X"]
    # the airframe's T split is 3.51 / 1.39 N (README): a little more unequal than the paper's
    # 3.5 / 1.4 N (Sigma T^1.5 +7.0 %), and the power ratio maps to endurance through the pack curve
    assert e["X"] / e["T"] == pytest.approx(1.077, abs=0.005)


# ======================================================================================
# Parameters and docs
# ======================================================================================
def test_failsafe_parameters_over_mavlink_are_validated_as_px4_values():
    from firmware_model.parameters import build_registry
    v = InProcessVehicle(1.0)
    reg = build_registry(v.com.ctrl, v.com)
    for name, default in (("NAV_DLL_ACT", 2), ("GF_ACTION", 2), ("GF_MAX_HOR_DIST", 100.0), ("GF_MAX_VER_DIST", 50.0),
                          ("BAT_LOW_THR", 0.15), ("BAT_CRIT_THR", 0.07), ("BAT_EMERGEN_THR", 0.05),
                          ("COM_LOW_BAT_ACT", 3), ("FQ_SENS_TOUT", 200.0), ("COM_DISARM_LAND", 2.0),
                          ("COM_DISARM_PRFLT", 10.0)):
        assert reg.get(name) == pytest.approx(default), name
    r = reg.set("COM_DISARM_PRFLT", 25.0)       # PX4's range is [-1, 20] s
    assert not r.accepted and r.value == pytest.approx(10.0)
    assert reg.spec("NAV_DLL_ACT").type == "INT32" and reg.spec("GF_MAX_HOR_DIST").unit == "m"
    r = reg.set("NAV_DLL_ACT", 4)               # inside [0, 6] but not a PX4 value
    assert not r.accepted and r.value == 2 and "must be one of [0, 1, 2, 3, 5, 6]" in r.reason
    assert not reg.set("BAT_CRIT_THR", 0.2).accepted          # would exceed BAT_LOW_THR
    assert not reg.set("GF_MAX_HOR_DIST", -1.0).accepted
    assert reg.set("NAV_DLL_ACT", 3).accepted and v.com.config.failsafe.nav_dll_act == 3
    assert reg.set("GF_MAX_HOR_DIST", 7.5).accepted and v.com.config.failsafe.gf_max_hor_dist_m == 7.5


def test_failsafe_config_file_errors_name_the_key(tmp_path):
    import yaml
    from foldquad_core.config import CONFIGS_DIR, ConfigError
    from firmware_model.mission.commander_settings import load_commander_config
    for key, value, match in (("nav_dll_act", 4, "failsafe.nav_dll_act"), ("bat_crit_thr", 0.5, "failsafe.bat_crit_thr"),
                              ("gf_max_ver_dist_m", "high", "failsafe.gf_max_ver_dist_m"),
                              ("gf_actoin", 2, "failsafe.gf_actoin: unknown key")):
        d = yaml.safe_load((CONFIGS_DIR / "gcs.yaml").read_text())
        d["failsafe"][key] = value
        p = tmp_path / "gcs.yaml"
        p.write_text(yaml.safe_dump(d))
        with pytest.raises(ConfigError, match=match):
            load_commander_config(p)


def test_sitl_failsafe_config_errors_name_the_key(tmp_path):
    import yaml
    from foldquad_core.config import CONFIGS_DIR, ConfigError
    for key, value, match in (("lockstep_timeout_s", 0.5, "sitl.lockstep_timeout_s"),
                              ("esc_timeout_ms", 0.0, "sitl.esc_timeout_ms"),
                              ("battery", {"cells": 0}, "sitl.battery.cells"),
                              ("battery", {"status_rate_hz": 7}, "battery.status_rate_hz"),
                              ("battery", {"capacity": 1}, "unknown key")):
        d = yaml.safe_load((CONFIGS_DIR / "sitl.yaml").read_text())
        d["sitl"][key] = value
        p = tmp_path / "sitl.yaml"
        p.write_text(yaml.safe_dump(d))
        link, root = load_link_config(p)
        with pytest.raises(ConfigError, match=match):
            load_sitl_config(root, link)


def test_failsafes_doc_table_names_every_parameter_and_existing_tests():
    import re
    from pathlib import Path
    from foldquad_core.tunables import param_bindings
    root = Path(__file__).resolve().parents[1]
    doc = (root / "docs" / "failsafes.md").read_text()
    for b in param_bindings(FailsafeConfig):
        assert f"`{b.name}`" in doc, b.name
    for name in ("esc_timeout_ms", "lockstep_timeout_s", "COM_DL_LOSS_T", "21196"):
        assert name in doc
    refs = re.findall(r"`(?:tests/(test_\w+)\.py::)?(test_\w+)`", doc)
    assert len(refs) >= 12
    sources = {p.stem: p.read_text() for p in (root / "tests").glob("test_*.py")}
    for f, t in refs:          # a qualified name must be in its file, a bare one in some test file
        where = [sources[f]] if f else list(sources.values())
        assert any(re.search(rf"^def {t}\(", text, re.M) for text in where), (f, t)


def test_endurance_command_prints_t_below_x(capsys):
    from foldquad.cli import main
    assert main(["endurance"]) == 0
    out = capsys.readouterr().out
    rows = {line.split()[0]: line for line in out.splitlines()[2:]}
    assert set(rows) == {"X", "H", "Y", "T"}
    assert rows["T"].rstrip().endswith("-7.2 %")       # the docs' and README's figure
    assert main(["endurance", "--threshold", "1.5"]) == 2


@pytest.mark.parametrize("nav_dll_act,mode,armed", [(1, Mode.LOITER, True), (3, Mode.LAND, True),
                                                    (6, None, False), (5, None, False)])
def test_datalink_loss_actions_hold_land_disarm_terminate(nav_dll_act, mode, armed):
    v = InProcessVehicle(20.0, failsafe={"nav_dll_act": nav_dll_act})
    v.take_off(2.0)
    mode_before = v.com.mode
    v.com.on_datalink_lost(10.5)           # the link's watchdog calls this after COM_DL_LOSS_T
    v.run_until(v.t + 2.0)
    mode = mode_before if mode is None else mode     # disarm / terminate leave the mode as it was
    (ev,) = v.events("datalink_lost")
    assert ev["action"] == {1: "hold", 3: "land", 5: "terminate", 6: "disarm"}[nav_dll_act]
    assert v.com.mode is mode and v.com.armed is armed
    if nav_dll_act == 3:
        assert v.velocity[2] > 0.2          # descending where it was (MPC_LAND_SPEED 0.5 m/s)
    if not armed:
        assert max(v.sitl.sim.motor_thrust_n) < 1e-6   # motors off 2 s: the vehicle fell
        assert v.sitl.sim.on_ground
    if nav_dll_act == 5:
        r = v.com.arm(True)
        assert r.result is MavResult.DENIED and "terminated" in r.reason   # no re-arming until a restart
    v.com.on_datalink_regained()
    assert [e["event"] for e in v.com.failsafe_events][-1] == "datalink_regained"
    assert v.com.mode is mode            # regaining the link reports, it does not undo the action


def test_datalink_loss_action_off_only_reports():
    v = InProcessVehicle(15.0, failsafe={"nav_dll_act": 0})
    v.take_off(2.0)
    mode = v.com.mode
    v.com.on_datalink_lost(10.5)
    v.run_until(v.t + 1.0)
    (ev,) = v.events("datalink_lost")
    assert ev["action"] == "" and v.com.mode is mode and v.com.armed and v.position[2] < -1.9


def test_a_failsafe_whose_action_is_not_taken_says_so():
    # a ground station that leaves after the landing: the datalink loss (NAV_DLL_ACT 2, return)
    # of a disarmed vehicle is reported, but its STATUSTEXT does not say "-> rtl": nothing flies
    v = InProcessVehicle(5.0)
    v.run_until(0.5)
    assert not v.com.armed
    v.com.on_datalink_lost(10.5)
    v.run_until(v.t + 0.1)
    (text,) = [t for t in v.texts if "datalink lost" in t]
    assert text.endswith("(rtl not taken: disarmed)") and "-> rtl" not in text, text
    assert v.com.mode is not Mode.RTL
    # in flight, the same loss returns home and says so
    w = InProcessVehicle(15.0)
    w.take_off(2.0)
    w.com.on_datalink_lost(10.5)
    w.run_until(w.t + 0.1)
    (text,) = [t for t in w.texts if "datalink lost" in t]
    assert text.endswith("-> rtl") and w.com.mode is Mode.RTL, text


def test_more_severe_failsafe_replaces_a_running_one_not_the_reverse():
    v = InProcessVehicle(20.0)
    v.take_off(2.0)
    v.com.failsafe.trigger("geofence_breach", FailsafeAction.LAND, "test")
    assert v.com.mode is Mode.LAND
    v.com.on_datalink_lost(10.5)                  # NAV_DLL_ACT 2 = return: less severe than land
    assert v.com.mode is Mode.LAND and v.com.failsafe_action is FailsafeAction.LAND


def test_takeoff_and_mission_start_outside_the_fence_are_refused():
    from firmware_model.mission.items import MissionLimits, validate_mission
    from firmware_model.mission.items import RawMissionItem
    v = InProcessVehicle(5.0, failsafe={"gf_max_ver_dist_m": 3.0, "gf_max_hor_dist_m": 10.0})
    v.run_until(0.3)
    r = v.com.takeoff(4.0)
    assert r.result is MavResult.DENIED and "GF_MAX_VER_DIST" in r.reason
    home = v.com.home
    items = [RawMissionItem(0, mav.MAV_FRAME_LOCAL_NED, mav.MAV_CMD_NAV_TAKEOFF, z=-2.0),
             RawMissionItem(1, mav.MAV_FRAME_LOCAL_NED, mav.MAV_CMD_NAV_WAYPOINT, param2=0.1, x=8.0, z=-2.0)]
    mission = validate_mission(items, MissionLimits(), home)
    assert v.com.check_mission_geofence(mission) is None
    v.com.set_mission(mission)
    # the fence shrinks after the upload: starting the mission is refused, naming the item
    c = dataclasses.replace(v.com.config, failsafe=dataclasses.replace(v.com.config.failsafe, gf_max_hor_dist_m=5.0))
    v.com.update_config(c)
    bad = v.com.check_mission_geofence(mission)
    assert bad.seq == 1 and int(bad.result) == mav.MAV_MISSION_INVALID_PARAM5_X
    r = v.com.start_mission(0)
    assert r.result is MavResult.DENIED and "item 1" in r.reason


# ======================================================================================
# The ground-station link (GcsLink in process, a pymavlink client on UDP)
# ======================================================================================
class _WallClock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def test_datalink_watchdog_is_armed_only_by_a_ground_station_heartbeat():
    from test_gcs_link import Harness
    clock = _WallClock()
    hh = Harness(clock=clock)
    try:
        # no ground-station heartbeat yet: 100 s of silence are no link loss
        for _ in range(20):
            clock.t += 5.0
            hh.tick()
        assert not hh.com.datalink_lost and not hh.com.failsafe_events
        hh.client.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        assert hh.run_until(lambda m: False, 0.3) is None      # let the link read it
        clock.t += hh.link.datalink_loss_timeout_s - 0.5
        hh.tick()
        assert not hh.com.datalink_lost                        # 9.5 s: not yet
        clock.t += 0.6
        hh.tick()
        assert hh.com.datalink_lost                            # 10.1 s without one: lost
        assert hh.run_until(lambda m: m.get_type() == "STATUSTEXT" and "datalink lost" in m.text, 2.0)
        hh.client.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        assert hh.run_until(lambda m: m.get_type() == "STATUSTEXT" and "datalink regained" in m.text, 2.0)
        assert not hh.com.datalink_lost
    finally:
        hh.close()


def test_battery_is_streamed_as_battery_status_and_in_sys_status():
    from test_gcs_link import Harness
    hh = Harness()
    try:
        assert hh.run_until(lambda m: m.get_type() == "HEARTBEAT", 2.0) is not None
        hh.client.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        # before a measurement: SYS_STATUS says "unknown", no BATTERY_STATUS
        s = hh.run_until(lambda m: m.get_type() == "SYS_STATUS", 3.0)
        assert s.voltage_battery == 65535 and s.current_battery == -1 and s.battery_remaining == -1
        assert not s.onboard_control_sensors_present & mav.MAV_SYS_STATUS_SENSOR_BATTERY
        hh.battery = BatteryStatus(0, 11.52, 14.3, 1500.0, 62000.0, 0.06, 3)   # the next tick's input
        b = hh.run_until(lambda m: m.get_type() == "BATTERY_STATUS", 3.0)
        assert b is not None and list(b.voltages[:4]) == [3840, 3840, 3840, 65535]
        assert b.current_battery == 1430 and b.battery_remaining == 6 and b.current_consumed == 1500
        # the commander's level is latched on a tick: 6 % is CRITICAL (BAT_CRIT_THR 7 %)
        b = hh.run_until(lambda m: m.get_type() == "BATTERY_STATUS"
                         and m.charge_state == mav.MAV_BATTERY_CHARGE_STATE_CRITICAL, 3.0)
        assert b is not None
        s = hh.run_until(lambda m: m.get_type() == "SYS_STATUS", 3.0)
        assert s.voltage_battery == 11520 and s.current_battery == 1430 and s.battery_remaining == 6
        bit = mav.MAV_SYS_STATUS_SENSOR_BATTERY
        assert s.onboard_control_sensors_present & bit and not s.onboard_control_sensors_health & bit
        assert not s.onboard_control_sensors_health & mav.MAV_SYS_STATUS_PREARM_CHECK   # arming refused
        assert any("battery critical" in t for t in hh.statustexts())
    finally:
        hh.close()


def test_sys_status_claims_the_geofence_healthy_inside_and_unhealthy_outside():
    # MAVProxy's fence module prints "fence breach" whenever SYS_STATUS's GEOFENCE health bit
    # is clear: the vehicle claims its fence (present), says whether it is on (enabled) and
    # whether the flown position is inside it (healthy)
    from test_gcs_link import Harness
    bit = mav.MAV_SYS_STATUS_GEOFENCE
    hh = Harness()

    def status():
        return hh.run_until(lambda m: m.get_type() == "SYS_STATUS", 3.0)
    try:
        s = status()
        assert s.onboard_control_sensors_present & bit and s.onboard_control_sensors_enabled & bit
        assert s.onboard_control_sensors_health & bit                    # at home: inside
        # WHEN the vehicle is put 150 m north of home (the fence is 100 m): unhealthy
        hh.sim.state = (150.0, *hh.sim.state[1:])
        s = hh.run_until(lambda m: m.get_type() == "SYS_STATUS" and not m.onboard_control_sensors_health & bit, 3.0)
        assert s is not None and s.onboard_control_sensors_enabled & bit and hh.com.failsafe.geofence_monitor.breached
        # back inside: healthy again
        hh.sim.state = (0.0, *hh.sim.state[1:])
        assert hh.run_until(lambda m: m.get_type() == "SYS_STATUS" and m.onboard_control_sensors_health & bit, 3.0)
        # GF_ACTION 0 (none): the fence is off, still present, not enabled
        fs = dataclasses.replace(hh.com.config.failsafe, gf_action=0)
        hh.com.update_config(dataclasses.replace(hh.com.config, failsafe=fs))
        s = hh.run_until(lambda m: m.get_type() == "SYS_STATUS" and not m.onboard_control_sensors_enabled & bit, 3.0)
        assert s is not None and s.onboard_control_sensors_present & bit
    finally:
        hh.close()


def test_gyro_bias_learner_finds_the_bias_under_the_estimate_noise():
    from firmware_model.control.blind_descent import GyroBiasLearner
    # GIVEN a gyro with the BMI088's turn-on offset and white noise, and an estimate whose
    # rates carry their own noise (σ 5 mrad/s), both about a moving true rate
    rng = np.random.default_rng(3)
    bias = (2.6e-3, -1.5e-3, 0.8e-3)
    g = GyroBiasLearner(time_constant_s=2.0)
    for k in range(1000):   # 10 s at 100 Hz
        w = 0.3 * math.sin(0.02 * k)
        gyro = [w + bias[i] + 2.44e-3 * rng.standard_normal() for i in range(3)]
        est = [w + 5e-3 * rng.standard_normal() for _ in range(3)]
        g.update(gyro, est, 0.01)
        if k == 500:
            g.update([math.nan] * 3, est, 0.01)   # a sensor that is off is skipped
    # THEN the learnt bias is the true one to the averaged noise: σ ≈ 5.6e-3 / √400 = 2.8e-4
    # rad/s for the 2 s exponential mean (equivalent to ~400 samples); 4σ = 1.1e-3
    assert g.bias_rad_s == pytest.approx(bias, abs=1.1e-3)
    assert g.corrected((1.0, 1.0, 1.0)) == pytest.approx(tuple(1.0 - b for b in g.bias_rad_s))
    with pytest.raises(ValueError):
        GyroBiasLearner(0.0)


# ======================================================================================
# Scenario runs (foldquad-fc --scenario, foldquad sim): the scenario driver's failsafes
# ======================================================================================
class ScenarioVehicle:
    """SitlServer + FcProcess(ScenarioDriver) in lockstep without sockets: a ``--scenario`` run."""

    def __init__(self, scenario: str = "hover", duration_s: float = 40.0, battery: dict | None = None,
                 failsafe: dict | None = None, seed: int = 7) -> None:
        link, root = load_link_config()
        cfg = load_sitl_config(root, link)
        if battery:
            cfg = dataclasses.replace(cfg, battery=dataclasses.replace(cfg.battery, **battery))
        af = load_airframe()
        sc = dataclasses.replace(load_scenario(scenario, af.formation_names), duration_s=duration_s)
        self.fc_log: list[str] = []
        self.sitl = SitlServer(link, cfg, sc, af, seed, log=lambda text: None)
        self.ctrl = FlightController(af, ControllerTuning.load(), link.hil_rate_hz, sc.initial_formation)
        fs = dataclasses.replace(FailsafeConfig(), **(failsafe or {}))
        self.driver = ScenarioDriver(sc, self.ctrl, fs, log=self.fc_log.append)
        self.fc = FcProcess(self.ctrl, self.driver, link.scaling, tick_us=link.tick_us)
        self.drop: set[int] = set()

    @property
    def t(self) -> float:
        return self.sitl.tick * self.sitl.tick_us * 1e-6

    def run_until(self, t_s: float, cond=None) -> bool:
        while self.t < t_s - 1e-9:
            self.sitl.lockstep_tick(
                lambda msgs: self.fc.handle([m for m in msgs if type(m).id not in self.drop], time.perf_counter()))
            if cond is not None and cond():
                return True
        return False

    @property
    def position(self) -> np.ndarray:
        return np.array(self.sitl.sim.truth_tuple()[1])

    def events(self, name: str) -> list[dict]:
        return [e for e in self.driver.failsafe_events if e["event"] == name]


def test_scenario_run_stale_estimate_flies_the_blind_descent_and_disarms():
    # GIVEN foldquad-fc --scenario hover, hovering at 2 m
    v = ScenarioVehicle("hover", 30.0)
    v.run_until(8.0)
    assert abs(v.position[2] + 2.0) < 0.05
    # WHEN the state estimate stops arriving (IMU and baro still do)
    v.drop.add(mav.MAVLINK_MSG_ID_ODOMETRY)
    t_loss = v.t
    landed = v.run_until(t_loss + 15.0, lambda: not v.ctrl.armed)
    # THEN the stale-sensor failsafe fires after sensor_timeout_ms (200 ms, + 1 tick of detection)
    (ev,) = v.events("sensors_stale")
    assert 0.2 - 1e-6 <= ev["t_s"] - t_loss <= 0.22
    assert v.driver.mode is Mode.LAND and v.driver.flight_mode == "AUTO.LAND"   # the log says so
    # AND the blind descent flies it down and disarms on touchdown (how far the gyro-only attitude
    # lets it drift is the blind descent's own test, test_stale_estimate_blind_descent_lands_and_disarms)
    assert landed and v.events("blind_touchdown") and v.sitl.sim.on_ground
    assert v.fc.counters["blind_ticks"] > 300        # >= 3 s of 0.5 m/s descent from 2 m
    assert v.events("blind_touchdown")[0]["t_s"] - t_loss < 8.0
    assert any(line.startswith("failsafe: sensors_stale at t=") for line in v.fc_log)
    assert v.fc.summary()["failsafe_events"] == v.driver.failsafe_events


def test_scenario_run_low_battery_returns_home_and_lands():
    # GIVEN a --scenario hover on a pack at 8 % (a scenario arms without a pre-arm check)
    v = ScenarioVehicle("hover", 40.0, battery={"initial_charge": 0.08})
    done = v.run_until(40.0, lambda: not v.ctrl.armed)
    # THEN LOW warns at once, CRITICAL (7 %) returns: above home already, so it lands there
    (low,) = v.events("battery_low")
    assert low["action"] == "warn" and low["t_s"] < 0.2
    (crit,) = v.events("battery_critical")
    # 8 % -> 7 % (22 mAh) in the climb, at its higher current: measured 2.4 s
    assert crit["action"] == "rtl" and 1.0 < crit["t_s"] < 6.0
    assert done and v.sitl.sim.on_ground and float(np.hypot(*v.position[:2])) < 0.2
    assert not v.sitl.battery.depleted and v.sitl.battery.state_of_charge > 0.03
    # the script ended with the failsafe: no formation change after it (hover changes at 15 s)
    segments = v.driver.finish(v.t)
    assert all(s["t_start_s"] <= crit["t_s"] for s in segments)


def test_foldquad_sim_geofence_breach_returns_home_and_ends_the_script():
    from foldquad.sim.closed_loop import run_closed_loop
    # GIVEN the square (4 m sides, 0.5 m/s) in process with a 2 m fence and GF_ACTION 3 (return)
    af = load_airframe()
    # (breach at ~14 s; the return holds above home ~7 s before the landing: landed ~36 s)
    sc = dataclasses.replace(load_scenario("square", af.formation_names), duration_s=45.0)
    log = run_closed_loop(sc, af, ControllerTuning.load(),
                          failsafe=dataclasses.replace(FailsafeConfig(), gf_max_hor_dist_m=2.0, gf_action=3))
    # THEN the breach is seen on the tick the flown estimate crosses 2 m (0.01 s resolution)
    (ev,) = [e for e in log.failsafe_events if e["event"] == "geofence_breach"]
    assert ev["action"] == "rtl"
    t, d = log.column("t_s"), np.hypot(log.column("est_x_m"), log.column("est_y_m"))
    first_out = float(t[np.argmax(d > 2.0)])
    assert ev["t_s"] == pytest.approx(first_out, abs=0.011)
    # AND it flies home and lands there (< 0.2 m), disarmed by the landing (motors at 0 N)
    assert np.hypot(log.column("x_m")[-1], log.column("y_m")[-1]) < 0.2 and log.column("z_m")[-1] > -0.05
    assert float(np.max(np.abs(log.column("thrust_cmd_n")[-100:]))) == 0.0
    assert float(np.max(d)) < 2.6               # overshoot past the fence while braking
    # the script's waypoints after the breach were not flown: corner 1 (4, 0) never reached
    assert log.waypoints_reached <= 1 and not log.errors


def test_scenario_driver_has_no_data_link_failsafe():
    # a scenario run has no ground station, so there is no data link to lose (docs/failsafes.md)
    af = load_airframe()
    drv = ScenarioDriver(load_scenario("hover", af.formation_names),
                         FlightController(af, ControllerTuning.load(), 100, "X"), log=lambda text: None)
    assert not hasattr(drv, "on_datalink_lost") and not drv.failsafe.datalink_lost


class _DegradedHost:
    """A FailsafeHost that records what the manager asks of it."""

    def __init__(self) -> None:
        self.armed, self.mode, self.calls = True, Mode.MISSION, []

    def failsafe_land(self) -> None:
        self.calls.append("land")
        self.mode = Mode.LAND

    def disarm(self, text: str) -> None:
        self.calls.append(f"disarm: {text}")
        self.armed = False

    def failsafe_hold(self) -> None: ...
    def failsafe_return(self) -> None: ...
    def failsafe_blind_descent(self) -> None: ...
    def auto_disarm(self, text: str = "landed, disarmed") -> None: ...


@pytest.mark.parametrize("held, allowed, want, armed", [
    (True, True, ["land"], True),                                      # the gyro on the mocap rates: land here
    (False, True, ["disarm: flight terminated: motors off"], False),   # no attitude source: terminate
    (False, False, [], True),                                          # CBRK_FLIGHTTERM: a warning only
])
def test_estimator_degraded_lands_or_terminates(held, allowed, want, armed):
    # GIVEN an armed vehicle in flight
    from firmware_model.mission.executor import FlightTaskConfig, LandDetector
    from firmware_model.mission.failsafe import FailsafeManager
    host, texts = _DegradedHost(), []
    det = LandDetector(FlightTaskConfig(), hover_thrust_n=9.81)
    det.landed = False
    fm = FailsafeManager(FailsafeConfig(), det, host, log=lambda s: None, notify=lambda t, s: texts.append(t))
    # WHEN the EKF says it lost the gyro (held on a fallback, or not)
    fm.on_estimator_degraded("gyro", "gyro no longer trusted", held, allowed)
    # THEN the failsafe lands / terminates / warns, and the STATUSTEXT names the sensor
    assert host.calls == want and host.armed is armed
    assert fm.events[-1]["event"] == "gyro_lost" and texts and texts[-1].startswith("failsafe: gyro lost: ")
    assert fm.terminated is (not held and allowed)
