"""The EKF's origin set at the first GPS fix that passes the checks (firmware_model/estimation/gps_origin.py),
and everything geodetic that follows it: the GPS fused about it, HOME_POSITION / GPS_GLOBAL_ORIGIN /
GLOBAL_POSITION_INT, a mission's global waypoints, the pre-arm check, the EKF2_REQ_* parameters.

The in-process vehicle is the SITL server and the controller process classes ticked in lockstep
without sockets (as tests/test_failsafes.py), flying on the onboard EKF with GPS aiding.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pytest

from foldquad_core.airframe import load_airframe
from foldquad_core.geo import HomePosition, global_to_ned, ned_to_global
from foldquad_core.hil.link_config import load_link_config
from foldquad_core.messages import GpsFix
from foldquad_core.mission_wire import RawMissionItem
from foldquad_core.scenario import load_scenario
from foldquad_sitl.sitl_process import SitlServer, load_sitl_config
from firmware_model.control.flight_controller import ControllerTuning, FlightController
from firmware_model.estimation.gps_origin import GpsOrigin, gps_check_failure
from firmware_model.estimation.onboard import OnboardEstimator
from firmware_model.estimation.params import load_ekf_params
from firmware_model.fc_process import FcProcess, _wire_estimator
from firmware_model.mavlink.mission_protocol import MissionProtocol, mavlink2
from firmware_model.mavlink.telemetry_streams import TelemetryStreams
from firmware_model.mission.commander import Commander, Mode
from firmware_model.mission.commander_settings import CommanderConfig
from firmware_model.mission.items import MissionLimits, validate_mission
from firmware_model.mission.settings import load_mission_settings
from firmware_model.sensor_inbox import SensorInbox

AF = load_airframe()
HOME = HomePosition(47.397742, 8.545594, 488.0)
PARAMS = load_ekf_params()          # configs/tuning/estimator.yaml: EKF2_REQ_GPS_H 0.5 s


def _fix(t_s: float, north_m: float = 0.0, east_m: float = 0.0, alt_m: float = 488.0, sats: int = 16,
         eph: float | None = 1.27, epv: float | None = 2.51, fix_type: int = 3) -> GpsFix:
    lat, lon, _ = ned_to_global(north_m, east_m, 0.0, HOME)
    return GpsFix(time_us=int(round(t_s * 1e6)), fix_type=fix_type, lat_deg=lat, lon_deg=lon, alt_m=alt_m,
                  position_ned_m=np.array((north_m, east_m, 488.0 - alt_m)), velocity_ned_m_s=np.zeros(3),
                  eph_m=eph, epv_m=epv, satellites_visible=sats)


def test_origin_set_at_the_first_fix_that_passes_not_before():
    # GIVEN 10 Hz fixes 1.3 m north / 0.8 m east of home (the receiver's offset), 4 satellites for the first
    # second (EKF2_REQ_NSATS 6), then 16; the EKF's estimate of where it stands: (0.2, -0.1, -0.3) m
    o = GpsOrigin(lambda: PARAMS)
    local = (0.2, -0.1, -0.3)
    set_at = None
    for k in range(25):
        t = 0.1 * k
        if o.offer(_fix(t, 1.3, 0.8, 489.0, sats=4 if t < 1.0 - 1e-9 else 16), local) and set_at is None:
            set_at = t
        if set_at is None:
            assert o.origin is None and o.refusal().startswith("EKF origin not set")
    # THEN not at the first passing fix (t = 1.0 s) but at the first after passing EKF2_REQ_GPS_H = 0.5 s
    assert set_at == pytest.approx(1.5)
    assert o.set_at_us == 1_500_000 and o.fixes_failed == 10 and o.refusal() == ""
    # ... placed so that the fix is where the EKF already was (no jump): to 1 mm (flat-earth round trip)
    n, e, d = o.to_ned(*ned_to_global(1.3, 0.8, -1.0, HOME))
    assert (n, e) == pytest.approx(local[:2], abs=1e-3)
    assert d == pytest.approx(local[2], abs=1e-6)       # origin altitude = GPS altitude + local down (EKF2)
    # ... and the origin itself sits the receiver's offset minus the local position from home
    on, oe, od = global_to_ned(o.origin.latitude_deg, o.origin.longitude_deg, o.origin.altitude_amsl_m, HOME)
    assert (on, oe) == pytest.approx((1.3 - 0.2, 0.8 + 0.1), abs=1e-3) and od == pytest.approx(-0.7, abs=1e-6)


@pytest.mark.parametrize("kw, why", [
    ({"fix_type": 2}, "no 3D fix (fix type 2)"),
    ({"sats": 5}, "5 satellites < EKF2_REQ_NSATS 6"),
    ({"sats": 255}, "unknown satellites < EKF2_REQ_NSATS 6"),
    ({"eph": 3.2}, "eph 3.20 m > EKF2_REQ_EPH 3 m"),
    ({"eph": None}, "eph unknown > EKF2_REQ_EPH 3 m"),
    ({"epv": 5.5}, "epv 5.50 m > EKF2_REQ_EPV 5 m"),
    ({}, ""),
])
def test_each_gps_check_names_what_failed(kw, why):
    assert gps_check_failure(_fix(0.0, **kw), PARAMS) == why


def test_req_gps_h_zero_sets_the_origin_at_the_first_good_fix():
    p = dataclasses.replace(PARAMS, gps_req_health_s=0.0)
    o = GpsOrigin(lambda: p)
    assert not o.offer(_fix(0.0, eph=4.0), (0.0, 0.0, 0.0))
    assert o.refusal() == "EKF origin not set: GPS check failed: eph 4.00 m > EKF2_REQ_EPH 3 m"
    assert o.offer(_fix(0.1), (0.0, 0.0, 0.0)) and o.set_at_us == 100_000


def test_ekf2_req_parameters_refused_out_of_range_with_the_value():
    from firmware_model.parameters import build_registry

    onboard = OnboardEstimator.build(AF, "gps", (0.0, 0.0, 0.0), 0.01)
    reg = build_registry(FlightController(AF, ControllerTuning.load(), 100, "X"), estimator=onboard)
    for name, bad, why in (("EKF2_REQ_NSATS", 3.0, "EKF2_REQ_NSATS: 3.0 must be >= 4"),
                           ("EKF2_REQ_EPH", 1.5, "EKF2_REQ_EPH: 1.5 must be >= 2 m"),
                           ("EKF2_REQ_EPV", 200.0, "EKF2_REQ_EPV: 200.0 must be <= 100 m"),
                           ("EKF2_REQ_GPS_H", math.nan, "EKF2_REQ_GPS_H: nan must be finite s")):
        r = reg.set(name, bad)
        assert not r.accepted and r.reason == why
    assert onboard.ekf.params.gps_req_nsats == 6 and onboard.ekf.params.gps_req_health_s == 0.5
    # a good value is live: the checks read it at the next fix
    assert reg.set("EKF2_REQ_NSATS", 10.0).accepted and onboard.ekf.params.gps_req_nsats == 10
    assert gps_check_failure(_fix(0.0, sats=9), onboard.ekf.params) == "9 satellites < EKF2_REQ_NSATS 10"


# ======================================================================================
# In process: SITL + controller process + commander, on the EKF with GPS
# ======================================================================================
class GpsVehicle:
    """SitlServer + FcProcess(Commander) with the onboard EKF aided by GPS, ticked by hand; the mission
    protocol follows the commander's home as GcsLink.poll does."""

    def __init__(self, duration_s: float, seed: int) -> None:
        link, root = load_link_config()
        cfg = load_sitl_config(root, link)
        self.sitl_home = cfg.home
        scenario = dataclasses.replace(load_scenario("hover", AF.formation_names), duration_s=duration_s)
        self.sitl = SitlServer(link, cfg, scenario, AF, seed, log=lambda line: None)
        ctrl = FlightController(AF, ControllerTuning.load(), link.hil_rate_hz, AF.formation_names[0])
        self.configured_home = load_mission_settings().home
        self.texts: list[str] = []
        self.com = Commander(ctrl, self.configured_home, CommanderConfig(), AF.formation_names,
                             log=self.texts.append)
        self.fc = FcProcess(ctrl, self.com, link.scaling, tick_us=link.tick_us)
        self.fc.sensor_inbox = SensorInbox(cfg.home)
        _wire_estimator(self.fc, "ekf", "gps", AF, (0.0, 0.0, 0.0), link.hil_rate_hz, self.texts.append,
                        home=self.configured_home)
        self.com.estimator = self.fc.onboard
        mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        self.protocol = MissionProtocol(mav, home=self.com.home, formation_names=AF.formation_names,
                                        on_mission_accepted=self.com.set_mission)
        self.tel = TelemetryStreams(mav, self.com, self.protocol, instance=0, rates_hz={}, max_rate_hz=50.0,
                                    now_s=0.0)
        self.k = 0

    @property
    def t(self) -> float:
        return self.k * self.sitl.tick_us * 1e-6

    def step(self) -> None:
        self.protocol.follow_home(self.com.home)
        self.sitl.lockstep_tick(lambda msgs: self.fc.handle(msgs, time.perf_counter()))
        self.texts += [e.text for e in self.com.drain_events() if e.text]
        self.k += 1

    def run_until(self, t_s: float) -> None:
        while self.t < t_s - 1e-9:
            self.step()

    @property
    def truth(self) -> np.ndarray:
        return np.array(self.sitl.sim.truth_tuple()[1])

    @property
    def gps_error_ned_m(self) -> np.ndarray:
        """The receiver's slowly wandering error now (what no estimator sees)."""
        return np.array(self.sitl.sensors.gps.drift_ned_m)


def _raw_mission(home: HomePosition, north_m: float, east_m: float) -> list[RawMissionItem]:
    lat0, lon0, _ = ned_to_global(0.0, 0.0, 0.0, home)
    lat, lon, _ = ned_to_global(north_m, east_m, 0.0, home)
    rel = 3   # MAV_FRAME_GLOBAL_RELATIVE_ALT
    return [RawMissionItem(0, rel, 22, x=lat0, y=lon0, z=2.0, param4=math.nan),               # take off to 2 m
            RawMissionItem(1, rel, 16, param1=4.0, param2=0.5, param4=math.nan, x=lat, y=lon, z=2.0),  # hold 4 s
            RawMissionItem(2, rel, 21, param4=math.nan, x=lat, y=lon, z=0.0)]                 # land there


def test_gps_vehicle_not_armable_until_origin_then_mission_lands_where_the_map_says():
    v = GpsVehicle(90.0, seed=4)
    # GIVEN a mission uploaded before the EKF has its origin (converted about the configured home)
    wp_ned = (3.0, 2.0)
    m = validate_mission(_raw_mission(v.configured_home, *wp_ned), MissionLimits(), v.com.home, AF.formation_names)
    v.protocol._install(m)                     # as an accepted upload does
    assert v.com.executor.mission.home == v.configured_home
    v.run_until(0.3)
    # THEN before the origin: not armable, with PX4's reason; no HOME_POSITION / GLOBAL_POSITION_INT
    assert not v.com.home_known and v.fc.onboard.origin.origin is None
    ok, why = v.com.prearm_check()
    assert not ok and why == "EKF origin not set: GPS checks passing, waiting for EKF2_REQ_GPS_H 0.5 s"
    assert v.com.set_mode(Mode.MISSION).ok
    r = v.com.arm(True)
    assert not r.ok and "EKF origin not set" in r.reason
    for key in ("home_position", "gps_global_origin", "global_position_int"):
        assert v.tel.build(key) is None, key
    # WHEN the checks have passed for EKF2_REQ_GPS_H (fixes valid every 0.1 s, 110 ms late): set at the
    # fix valid at 0.5 s, which arrives at 0.61 s
    v.run_until(0.65)
    o = v.fc.onboard.origin
    assert o.origin is not None and o.set_at_us == 500_000
    assert v.com.home is o.origin and v.com.home_known
    assert any(t.startswith("EKF: origin set at the GPS fix of t = 0.50 s") for t in v.texts)
    # ... the origin is off the true home by the receiver's error (1.27 m sigma per axis): within 4 sigma
    off = np.array(global_to_ned(o.origin.latitude_deg, o.origin.longitude_deg, o.origin.altitude_amsl_m,
                                 v.sitl_home))
    assert np.hypot(*off[:2]) < 4 * 1.27 * math.sqrt(2)
    # ... HOME_POSITION and GPS_GLOBAL_ORIGIN are that origin, GLOBAL_POSITION_INT about it
    for key in ("home_position", "gps_global_origin"):
        msg = v.tel.build(key)
        assert (msg.latitude, msg.longitude) == (round(o.origin.latitude_deg * 1e7), round(o.origin.longitude_deg * 1e7))
    # ... the stored mission was converted again about the origin: the waypoint's local position moved by
    # the origin's offset from the configured home (to 1 mm)
    cfg_in_origin = np.array(global_to_ned(v.configured_home.latitude_deg, v.configured_home.longitude_deg,
                                           v.configured_home.altitude_amsl_m, o.origin))
    assert v.com.executor.mission.home is o.origin
    wp = v.com.executor.mission.items[1]
    assert np.asarray(wp.position_ned_m)[:2] == pytest.approx(np.array(wp_ned) + cfg_in_origin[:2], abs=1e-3)
    # ... and the vehicle is armable
    v.run_until(1.0)
    assert v.com.prearm_check() == (True, "")
    assert v.com.arm(True).ok
    # THEN GLOBAL_POSITION_INT agrees with the truth within the receiver's error: the receiver's own error
    # now (its drift, which nothing onboard sees) plus the EKF's lag behind the fixes (EKF2_GPS_P_NOISE 0.5 m
    # against the receiver's 0.1 m scatter): measured 0.29 / 0.21 m at most on seeds 4 / 5, bound 0.5 m;
    # against the truth itself (1.9 / 2.5 m) only the receiver's 5 sigma (1.27 m per axis)
    worst_vs_receiver, worst_vs_truth = 0.0, 0.0
    while v.t < 85.0 and v.com.armed:
        v.step()
        if v.k % 50 == 0 and v.t > 5.0:
            g = v.tel.build("global_position_int")
            tn = global_to_ned(g.lat * 1e-7, g.lon * 1e-7, g.alt * 1e-3, v.sitl_home)
            err = np.array(tn[:2]) - v.truth[:2]
            worst_vs_truth = max(worst_vs_truth, float(np.hypot(*err)))
            worst_vs_receiver = max(worst_vs_receiver, float(np.hypot(*(err - v.gps_error_ned_m[:2]))))
            assert g.relative_alt == pytest.approx(-1000 * v.com.estimate.position_ned_m[2], abs=1.0)
    assert worst_vs_receiver < 0.5, worst_vs_receiver
    assert worst_vs_truth < 5 * 1.27 * math.sqrt(2)
    # THEN the mission flew and landed where the waypoint is on the true map, off by the receiver's error
    # at the time: true position = waypoint − receiver error, within 0.5 m (the EKF's lag as above and the
    # landing; measured 0.28 / 0.02 m on seeds 4 / 5); 1.5 / 2.2 m from the waypoint itself
    assert not v.com.armed and v.com.mission_seq >= 2, v.texts
    landed_err = v.truth[:2] - (np.array(wp_ned) - v.gps_error_ned_m[:2])
    assert np.hypot(*landed_err) < 0.5, (landed_err, v.texts)
    assert np.hypot(*(v.truth[:2] - np.array(wp_ned))) < 5 * 1.27 * math.sqrt(2)


def test_mocap_estimator_keeps_the_configured_home_and_is_armable():
    onboard = OnboardEstimator.build(AF, "mocap", (0.0, 0.0, 0.0), 0.01, home=HOME)
    assert onboard.origin.origin is HOME and onboard.origin_refusal() == ""
    com = Commander(FlightController(AF, ControllerTuning.load(), 100, "X"), HOME, CommanderConfig(),
                    AF.formation_names)
    com.estimator = onboard
    assert com.home is HOME and com.home_known


def test_scenario_hover_on_gps_arms_at_the_origin_and_holds_within_the_target():
    """foldquad sim --scenario hover --estimator ekf --aiding gps (seed 1, shortened to 30 s)."""
    from foldquad.sim.closed_loop import timed_run

    sc = dataclasses.replace(load_scenario("hover", AF.formation_names), duration_s=30.0)
    log, s = timed_run(sc, AF, ControllerTuning.load(), seed=1, estimator="ekf", aiding="gps")
    d = log.data
    armed_at = float(d["t_s"][np.argmax(d["thrust_cmd_n"] > 0.0)])
    assert armed_at == pytest.approx(0.61, abs=0.011)          # the fix valid at 0.5 s, arrived 110 ms later
    settled = d["t_s"] >= sc.settle_time_s
    h = np.hypot(d["x_m"] - d["ref_x_m"], d["y_m"] - d["ref_y_m"])[settled]
    z = np.abs(d["z_m"] - d["ref_z_m"])[settled]
    # issue 17's target (1.5 m / 1 m): seed 1 measured 0.82 / 0.48 m over 65 s; before the origin 2.01 / 0.48
    assert h.max() < 1.5 and z.max() < 1.0
    assert s["estimator"]["position_error_max_m"][0] < 1.5


def test_gcs_link_follows_the_origin_home_position_and_the_stored_mission():
    """Over a real GcsLink (UDP on localhost, tests/test_gcs_link.py's harness): before the origin no
    HOME_POSITION (REQUEST_MESSAGE: TEMPORARILY_REJECTED) and an arm refused with the reason; once set,
    HOME_POSITION / GPS_GLOBAL_ORIGIN carry it and the poll converts the stored mission again about it."""
    from pymavlink.dialects.v20 import common as mav
    from test_gcs_link import Harness

    hh = Harness()
    try:
        onboard = OnboardEstimator.build(AF, "gps", (0.0, 0.0, 0.0), 0.01)
        hh.com.estimator = onboard               # from the start, as foldquad-fc wires it
        assert hh.run_until(lambda m: m.get_type() == "HEARTBEAT", 5.0) is not None
        hh.client.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        cfg_home = hh.com.home
        m = validate_mission(_raw_mission(cfg_home, 3.0, 2.0), MissionLimits(), cfg_home, AF.formation_names)
        hh.link.protocol._install(m)
        for _ in range(150):     # the land detector settles (1 s of sim time)
            hh.tick()
        ack = hh.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_HOME_POSITION)
        assert ack.result == mav.MAV_RESULT_TEMPORARILY_REJECTED
        ack = hh.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        assert ack.result == mav.MAV_RESULT_DENIED
        # (STATUSTEXT splits the text into 50-byte chunks)
        assert "pre-arm check failed: EKF origin not set: no GPS fix yet" in "".join(hh.statustexts())
        assert not any(mm.get_type() in ("HOME_POSITION", "GPS_GLOBAL_ORIGIN", "GLOBAL_POSITION_INT")
                       for _, mm in hh.received)
        # WHEN the EKF sets its origin 1.1 m north, 2.2 m east of the configured home (as a fix would)
        lat, lon, _ = ned_to_global(1.1, 2.2, 0.0, cfg_home)
        onboard.origin.origin = HomePosition(lat, lon, 489.5)
        hh.tick()
        # THEN the stored mission is about it: the waypoint 1.1 m / 2.2 m nearer (to 1 mm)
        assert hh.link.protocol.home is onboard.origin.origin and hh.com.executor.mission.home is onboard.origin.origin
        wp = hh.com.executor.mission.items[1]
        assert np.asarray(wp.position_ned_m)[:2] == pytest.approx((3.0 - 1.1, 2.0 - 2.2), abs=1e-3)
        for msg_id, name in ((mav.MAVLINK_MSG_ID_HOME_POSITION, "HOME_POSITION"),
                             (mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, "GPS_GLOBAL_ORIGIN")):
            assert hh.command(mav.MAV_CMD_REQUEST_MESSAGE, msg_id).result == mav.MAV_RESULT_ACCEPTED
            got = hh.seen_or_wait(lambda mm: mm.get_type() == name)
            assert (got.latitude, got.longitude, got.altitude) == (round(lat * 1e7), round(lon * 1e7), 489500)
    finally:
        hh.close()
