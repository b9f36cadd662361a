"""firmware_model/fc_process.py: FcProcess answering HIL batches in process (no socket).

The SITL's own lockstep tick (foldquad_sitl.sitl_process.SitlServer) makes the HIL messages,
FcProcess.handle answers them, and the answer is decoded as the SITL decodes it.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from foldquad_core.airframe import formation_angles, load_airframe
from foldquad_core.constants import GRAVITY_M_S2
from foldquad_core.hil import codec as hc
from foldquad_core.hil.link_config import load_link_config
from foldquad_core.scenario import load_scenario
from foldquad_sitl.sitl_process import SitlServer, load_sitl_config
from firmware_model.control.flight_controller import ControllerTuning, FlightController
from firmware_model.fc_process import FcProcess
from firmware_model.mission.scenario_driver import ScenarioDriver
from firmware_model.sensor_inbox import SensorInbox

mav = hc.mavlink2


def _rig(control_every: int = 1, duration_s: float = 2.0):
    """The SITL server and a controller process flying the hover scenario, both in process."""
    link, root = load_link_config()
    af = load_airframe()
    sc = dataclasses.replace(load_scenario("hover", af.formation_names), duration_s=duration_s)
    sitl = SitlServer(link, load_sitl_config(root, link), sc, af, 7, log=lambda text: None)
    ctrl = FlightController(af, ControllerTuning.load(), link.hil_rate_hz, "X")
    fc = FcProcess(ctrl, ScenarioDriver(sc, ctrl, log=lambda text: None), link.scaling, tick_us=link.tick_us,
                   control_every=control_every)
    return link, af, sitl, fc


def _commands(replies: list, scaling) -> list:
    """The ActuatorCommands of the HIL_ACTUATOR_CONTROLS among ``replies``, decoded as the SITL does."""
    out = []
    for m in replies:
        if type(m).id == mav.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS:
            prev = hc.initial_command([0.0] * 4, int(m.time_usec))
            dec = hc.decode_actuator_controls(m, scaling, prev)
            # nothing the controller sent was out of range or non-finite
            assert dec.clamped == 0 and dec.rejected == 0, (dec.clamped_mask, dec.rejected_mask)
            out.append((int(m.time_usec), dec.command, bool(dec.lockstep)))
    return out


def _fly(sitl, fc, ticks: int, link) -> list:
    """``ticks`` lockstep ticks; every reply's decoded commands, tick by tick."""
    per_tick = []

    def answer(msgs):
        replies = fc.handle(msgs, time.perf_counter())
        per_tick.append(_commands(replies, link.scaling))
        return replies

    for _ in range(ticks):
        assert sitl.lockstep_tick(answer)
    return per_tick


def test_one_tick_of_hil_messages_gets_one_finite_actuator_command():
    link, af, sitl, fc = _rig()
    # WHEN the SITL's first tick (ODOMETRY, ACTUATOR_OUTPUT_STATUS, HIL_SENSOR, ...) is answered
    (only,) = _fly(sitl, fc, 1, link)
    # THEN exactly one HIL_ACTUATOR_CONTROLS, stamped with the tick's time (0 us), lockstep flag set
    assert len(only) == 1
    t_us, cmd, lockstep = only[0]
    assert t_us == 0 and lockstep
    assert np.all(np.isfinite(cmd.torque_nm)) and math.isfinite(cmd.thrust_n)
    # the scenario arms at once and asks to climb: thrust above 0, at most the airframe's maximum
    assert cmd.armed and 0.0 < cmd.thrust_n <= af.max_total_thrust_n
    # the servos are held at the initial formation X (45 deg each); 1e-4 rad: the channel is the
    # angle normalised to [-1, 1] over the servo range in a float32 and back
    np.testing.assert_allclose(cmd.arm_angle_targets_rad, formation_angles(af, "X"), rtol=0, atol=1e-4)
    assert fc.counters["ticks"] == 1 and fc.counters["no_input_ticks"] == 0 and fc.errors == []


def test_a_tick_with_nothing_to_fly_on_answers_the_safe_command():
    link, af, _, fc = _rig()
    # GIVEN a HIL_SENSOR alone: no ODOMETRY, no ACTUATOR_OUTPUT_STATUS yet
    imu = hc.hil_sensor_message(20_000, (0.0, 0.0, -GRAVITY_M_S2), (0.0, 0.0, 0.0), 1013.25, 0.0, 20.0)
    replies = fc.handle([imu], time.perf_counter())
    # THEN the answer is the safe command (disarmed, zero wrench, the arms at their targets),
    # stamped with the sensor's time, so lockstep goes on; counted as a no-input tick
    (got,) = _commands(replies, link.scaling)
    t_us, cmd, _ = got
    assert t_us == 20_000 and cmd.armed is False and cmd.thrust_n == 0.0
    np.testing.assert_array_equal(cmd.torque_nm, np.zeros(3))
    np.testing.assert_allclose(cmd.arm_angle_targets_rad, formation_angles(af, "X"), rtol=0, atol=1e-4)
    assert fc.counters["no_input_ticks"] == 1 and fc.counters["ticks"] == 1
    assert fc.last_t_s == 0.02


def test_a_slower_loop_holds_the_command_between_its_control_steps():
    link, _, sitl, fc = _rig(control_every=2)
    # WHEN the controller computes on every 2nd HIL tick, for 20 ticks
    per_tick = _fly(sitl, fc, 20, link)
    # THEN every tick is answered; the odd ticks repeat the even tick's command re-stamped
    assert all(len(r) == 1 for r in per_tick)
    for k in range(1, 20, 2):
        (t_held, held, _), = per_tick[k]
        (t_prev, prev, _), = per_tick[k - 1]
        assert t_held == k * link.tick_us and t_prev == (k - 1) * link.tick_us
        assert held.thrust_n == prev.thrust_n and held.armed == prev.armed
        np.testing.assert_array_equal(held.torque_nm, prev.torque_nm)
        np.testing.assert_array_equal(held.arm_angle_targets_rad, prev.arm_angle_targets_rad)
    # the computed ticks do compute: a new solve each time gives a new torque
    assert len({tuple(per_tick[k][0][1].torque_nm) for k in range(0, 20, 2)}) == 10
    assert fc.counters["ticks"] == 20 and fc.counters["held_ticks"] == 10


def test_the_summary_counts_the_ticks_and_the_logic_figures():
    link, _, sitl, fc = _rig()
    # WHEN 30 ticks (0.3 s) are flown and the final summary is taken
    _fly(sitl, fc, 30, link)
    s = fc.summary(final=True)
    # THEN it counts 30 ticks, the last at 0.29 s, every one flown on fresh input
    assert s["final"] is True and s["ticks"] == 30 and s["counters"]["ticks"] == 30
    assert abs(s["last_tick_t_s"] - 0.29) < 1e-9
    assert s["counters"]["no_input_ticks"] == 0 and s["counters"]["held_ticks"] == 0
    assert s["counters"]["decode_errors"] == 0 and s["errors"] == []
    # hover.yaml: one waypoint, not reached in 0.3 s; the switching model flies X; no solver failed
    assert s["waypoints_total"] == 1 and s["waypoints_reached"] == 0
    assert s["models"] == ["X"] and s["attitude_failures"] == 0 and s["position_failures"] == 0
    # the compute percentiles come from 30 samples: finite, p50 <= p99 <= max
    assert 0.0 < s["compute_p50_us"] <= s["compute_p99_us"] <= s["compute_max_us"]


def test_with_send_the_reply_leaves_before_the_ticks_bookkeeping_and_nothing_else_changes():
    # GIVEN two identical rigs (hover, seed 7), one answered through handle(send=) as
    # FcProcess.run does, one through handle() as in-process callers do
    link, _, sitl_a, fc_a = _rig()
    _, _, sitl_b, fc_b = _rig()
    home = hc.home_from_section(load_link_config()[1].section("sitl").section("home"))
    fc_a.sensor_inbox, fc_b.sensor_inbox = SensorInbox(home), SensorInbox(home)   # as main() wires them
    after_ticks: list[float] = []
    wrapped = fc_a.logic.after_tick

    def after_tick(t_s: float) -> None:
        after_ticks.append(t_s)
        wrapped(t_s)

    fc_a.logic.after_tick = after_tick
    seen_at_send: list[tuple[int, int, bool]] = []   # (replies, after_tick calls so far, frame taken)
    sent: list = []

    def answer_with_send(msgs):
        t_us = next(m.time_usec for m in msgs if type(m).id == mav.MAVLINK_MSG_ID_HIL_SENSOR)

        def send(replies):
            frame = fc_a.sensor_frame
            seen_at_send.append((len(replies), len(after_ticks), frame is not None and frame.time_us == t_us))
            sent.extend(replies)
        left = fc_a.handle(msgs, time.perf_counter(), send)
        assert left == []
        return list(sent[-1:])

    ticks = 40
    for _ in range(ticks):
        assert sitl_a.lockstep_tick(answer_with_send)
        assert sitl_b.lockstep_tick(lambda msgs: fc_b.handle(msgs, time.perf_counter()))
    # THEN each tick's one reply was handed over before that tick's after_tick ran and before its
    # sensor frame was taken (nothing flies on it here: no onboard estimator, no listener) ...
    assert seen_at_send == [(1, k, False) for k in range(ticks)]
    assert len(after_ticks) == ticks and fc_a.sensor_frame.time_us == (ticks - 1) * link.tick_us
    # ... and the flight is the same to the bit: the SITL's log rows (state, command; the wall-time
    # column 36 aside), the controller's counters, models, logic segments and measurement counts
    np.testing.assert_array_equal(np.delete(sitl_a.last_row, 36), np.delete(sitl_b.last_row, 36))
    assert sitl_a.sim.state == sitl_b.sim.state
    sa, sb = fc_a.summary(), fc_b.summary()
    for key in ("ticks", "counters", "models", "formation_segments", "measurements", "errors", "waypoints_reached"):
        a, b = sa[key], sb[key]
        if key == "counters":   # deadline misses count wall time (a slow first tick on a busy machine)
            a, b = ({k: v for k, v in d.items() if not k.startswith("deadline_misses")} for d in (a, b))
        assert a == b, key
    # the SITL's motion capture (100 Hz, configs/sitl.yaml) reached the late-taken frames: one pose a tick
    # after the first (its 10 ms latency)
    assert sa["measurements"]["mocap_poses"] == ticks - 1


def test_realtime_backlog_every_sample_reaches_the_ekf():
    """--realtime after a stall: a batch carries several ticks' HIL_SENSOR (and poses). Only the
    newest is answered, but the onboard EKF takes every sample, as an IMU driver buffers them: its
    state after the batch equals, to the bit, that of a controller fed the same ticks one by one.
    (Before, the skipped samples never reached the filter: it predicted over the gap with one
    sample, and after a 2 x 150 ms stall of the real-time hover the gyro's check saw the missed
    rotation as a gyro fault and landed the vehicle: foldquad bench stall.)"""
    from firmware_model.fc_process import _wire_estimator
    link, af, sitl, _ = _rig(duration_s=3.0)
    cfg = load_sitl_config(load_link_config()[1], link)
    sc = dataclasses.replace(load_scenario("hover", af.formation_names), duration_s=3.0)

    def controller(realtime: bool) -> FcProcess:
        ctrl = FlightController(af, ControllerTuning.load(), link.hil_rate_hz, "X")
        fc = FcProcess(ctrl, ScenarioDriver(sc, ctrl, log=lambda text: None), link.scaling, tick_us=link.tick_us,
                       realtime=realtime)
        fc.sensor_inbox = SensorInbox(cfg.home)
        _wire_estimator(fc, "ekf", "mocap", af, sc.start_position_ned_m, link.hil_rate_hz, lambda text: None,
                        home=cfg.home)
        return fc

    one_by_one, realtime = controller(False), controller(True)
    ticks: list[list] = []
    for _ in range(120):          # 1.2 s: the EKF has aligned on the poses and the vehicle armed
        sitl.lockstep_tick(lambda msgs: (ticks.append(list(msgs)), one_by_one.handle(msgs, time.perf_counter()))[1])
    for msgs in ticks[:100]:
        realtime.handle(msgs, time.perf_counter())
    batch = [m for msgs in ticks[100:] for m in msgs]          # 20 ticks in one batch
    replies = realtime.handle(batch, time.perf_counter())
    # THEN one answer (the newest tick), 19 samples taken by the EKF only ...
    newest = [int(m.time_usec) for m in batch if type(m).id == mav.MAVLINK_MSG_ID_HIL_SENSOR][-1]
    assert [t for t, _, _ in _commands(replies, link.scaling)] == [newest]
    assert realtime.counters["skipped_sensor_msgs"] == 19 and realtime.counters["backlog_samples_estimated"] == 19
    # ... and the filter is where the one fed tick by tick is, to the bit
    a, b = one_by_one.onboard.ekf, realtime.onboard.ekf
    assert a.stats["predictions"] == b.stats["predictions"]
    np.testing.assert_array_equal(np.asarray(a.P), np.asarray(b.P))
    ea, eb = one_by_one.estimate, realtime.estimate
    assert ea.time_us == eb.time_us
    np.testing.assert_array_equal(ea.position_ned_m, eb.position_ned_m)
    np.testing.assert_array_equal(ea.quaternion_wxyz, eb.quaternion_wxyz)
