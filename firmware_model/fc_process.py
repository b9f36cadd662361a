"""``foldquad-fc``: the flight controller as a process on the HIL link (TCP client).

It builds the :class:`~firmware_model.control.flight_controller.FlightController` first, then
connects (retrying until the SITL is up). Its only clock is the ``time_usec`` of
HIL_SENSOR ``id`` 0: on each one it runs the tick (position MPC every Nth, attitude MPC
every tick) on the latest ODOMETRY and ACTUATOR_OUTPUT_STATUS and answers with exactly
one HIL_ACTUATOR_CONTROLS for that ``time_usec`` (lockstep). In ``--realtime`` it answers
only the newest HIL_SENSOR of a batch (older ones are stale; counted) and clears the
lockstep flag.

Each tick it drives one :class:`~firmware_model.mission.flight_logic.FlightLogic`. With
``--scenario`` that is the :class:`~firmware_model.mission.scenario_driver.ScenarioDriver`
(arming at t = 0, waypoints, formation changes from the scenario file), as in ``foldquad
sim``. Without it the vehicle is flown from a ground station: the logic is the
:class:`~firmware_model.mission.commander.Commander` and the
:class:`~firmware_model.mavlink.gcs_link.GcsLink` (PX4's UDP ports, configs/gcs.yaml) is
polled, without blocking, after every tick and while waiting for HIL input.

With ``--report-compute`` it sends, just before each HIL_ACTUATOR_CONTROLS and in the
same ``send``, a NAMED_VALUE_FLOAT ``cpu_us`` = its compute time for that tick (µs, from
the receipt of the tick to the reply), ``time_boot_ms`` = t_k / 1000; the SITL uses it
for ``--slowdown``.

Lifetime (docs/mavlink.md, "Lifetime"): the controller flies as long as the SITL does.
The run ends when the SITL sends HEARTBEAT with ``system_status`` MAV_STATE_POWEROFF and
closes the link (one line: the SITL left; exit 0), or on SIGINT/SIGTERM/SIGHUP: the tick in
progress ends, the controller sends the SITL its own POWEROFF heartbeat (its goodbye),
flushes its logs and exits 0 well within 2 s. A link closed without the marker exits 4
(the SITL vanished).

Flight record, in ``--log-dir`` (default ``runs/vehicle-<UTC time>/``, the SITL's folder:
the time comes from the SYSTEM_TIME the SITL sends first): ``fc_log.arrows`` (per answered
tick: references, command, solve and compute times, model; streamed, flushed at least once
per wall second), ``fc_summary.json`` (rewritten atomically every 5 s of wall time with
``"final": false``, at exit with ``"final": true``) and, flown from a ground station,
``gcs.tlog`` (every MAVLink packet on the ground-station links, MAVProxy's format).
"""

from __future__ import annotations

import foldquad_core.one_blas_thread  # noqa: F401  (first, before numpy loads: it starts one BLAS thread)

import argparse
import dataclasses
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from foldquad_core.process_priority import (add_priority_options, apply_priority_options, limit_blas_threads,
                                            realtime_priority_in_force, scheduling_in_force)
from foldquad_core.gc_pauses import GcPauseMonitor, freeze_startup_heap
from foldquad_core.hil import codec as hc
from foldquad_core.airframe import load_airframe
from firmware_model.mission.commander_settings import GCS_CONFIG_FILE, load_commander_config
from firmware_model.mission.flight_logic import FlightLogic
from foldquad_core.cli_options import (BAD_VALUE_ERRORS, DURATION_S, SEED, OneLineParser, estimator_options,
                                      shared_options, usage_error)
from foldquad_core.tunables import arg_choices
from foldquad_core.hil.stream import GOODBYE_DRAIN_S, LinkClosedError, MavlinkStream, connect_with_retry, hil_port
from foldquad_core.attitude import quaternion_to_euler
from foldquad_core.messages import ActuatorCommand
from foldquad_core.hil.exit_codes import EXIT_PEER_LOST
from foldquad_core.hil.link_config import SITL_CONFIG_FILE, check_scaling_against, load_link_config
from foldquad_core.atomic_file import write_json_atomic
from foldquad_core.flight_log import flush_with_checkpoint, FlightLogWriter
from foldquad_core.flight_log import warm_up as warm_up_flight_log
from foldquad_core.log_folder import vehicle_log_dir
from foldquad_core.process_stats import DeadlineMisses, peak_rss_mb
from foldquad_core.stop_signals import StopRequested, StopSignals
from foldquad_core.streaming_stats import LogHistogram
from foldquad_core.targets import TARGETS_FILE, check_loop_rate, select_target
from foldquad_core.finite import all_finite
from firmware_model.control.attitude_mpc import AttitudeMpcTuning
from firmware_model.control.controllers import CONTROLLER_NAMES
from firmware_model.control.degraded_flight import DegradedFlight
from firmware_model.control.failure_detector import load_failure_detector_config
from firmware_model.sensor_health import SensorHealthMonitor
from firmware_model.sensor_inbox import SensorInbox
from firmware_model.control.flight_controller import ControllerTuning, FlightController, with_bus_delay

#: Longest wait for HIL input between two GCS-link polls when a ground station is attached, s.
GCS_POLL_WAIT_S = 0.02
#: Longest wait for HIL input without a ground station, s: a stop request is seen this fast.
IDLE_WAIT_S = 0.2
#: Wall-clock wait for the SITL's first message after connecting, s.
FIRST_MESSAGE_TIMEOUT_S = 30.0
FC_LOG_FILE = "fc_log.arrows"
FC_SUMMARY_FILE = "fc_summary.json"

mav = hc.mavlink2
#: HIL_SENSOR groups the blind descent reads (gyro, accel, baro).
_IMU_BARO_FIELDS = hc.FIELDS_ACCEL | hc.FIELDS_GYRO | hc.FIELDS_BARO
#: The estimator's measurements besides HIL_SENSOR (firmware_model.sensor_inbox).
_MEASUREMENT_IDS = (mav.MAVLINK_MSG_ID_HIL_GPS, mav.MAVLINK_MSG_ID_VISION_POSITION_ESTIMATE)

#: Columns of ``fc_log.arrows`` (one row per answered tick; ``model`` and ``flight_mode`` (the
#: commander's PX4 mode name, or ``scenario``) are string columns, ``armed`` is 1 or 0).
FC_COLUMNS = (
    "t_us", "ref_x_m", "ref_y_m", "ref_z_m", "ref_vx_m_s", "ref_vy_m_s", "ref_vz_m_s",
    "ref_roll_rad", "ref_pitch_rad", "ref_yaw_rad", "thrust_cmd_n", "torque_cmd_x_nm",
    "torque_cmd_y_nm", "torque_cmd_z_nm", "att_solve_us", "pos_solve_us", "compute_us", "model",
    "flight_mode", "armed",
    # the estimate the controller flew on (the SITL's ODOMETRY, or the onboard EKF's)
    "est_x_m", "est_y_m", "est_z_m", "est_roll_rad", "est_pitch_rad", "est_yaw_rad",
)


class FcProcess:
    """Wiring of the controller process: link, controller, flight logic, log.

    Parameters
    ----------
    controller : FlightController
    logic : FlightLogic
        The commander (ground-station runs) or the scenario driver (``--scenario``).
    scaling : HilLinkScaling
    realtime : bool
    report_compute : bool
    tick_us : int
    gcs : GcsLink or None
        Polled after every tick and while waiting (ground-station mode).
    stop : StopSignals, optional
        Checked at every batch and wait (default: a never-requested one).
    """

    def __init__(self, controller: FlightController, logic: FlightLogic, scaling: hc.HilLinkScaling,
                 *, realtime: bool = False, report_compute: bool = False,
                 tick_us: int = 10_000, gcs=None, control_every: int = 1, stop: StopSignals | None = None) -> None:
        self.ctrl = controller
        self.logic = logic
        self.gcs = gcs
        self.scaling = scaling
        self.realtime = realtime
        self.report_compute = report_compute
        self.tick_us = tick_us
        # a target's slower loop: compute on every Nth HIL tick, answer the others with the held command
        self.control_every = control_every
        self.sim_clock = None   # the ground-station radios' clock in lockstep (set in main)
        self._held: ActuatorCommand | None = None
        self._last_row: tuple | None = None   # the newest log row (a held tick repeats it)
        self._tail: tuple | None = None       # a controlled tick's bookkeeping, run by _finish_tick
        self._reply_ready_s = 0.0             # perf_counter when the newest reply was ready
        self.stop = stop or StopSignals()
        self.flight_log: FlightLogWriter | None = None
        self.log_dir: Path | None = None
        self.models: list[str] = []
        self.compute_hist_us = LogHistogram()
        #: SYSTEM_TIME.time_unix_usec from the SITL (its start time, for the log-folder name), s.
        self.peer_start_unix_s: float | None = None
        #: Why the run ended: "the SITL left", "stopped by SIGTERM", "the SITL vanished".
        self.end_reason: str | None = None
        self.wall_time_s = 0.0
        self._t_start: float | None = None
        self._stream: MavlinkStream | None = None   # the HIL link (run), for its counters
        self._last_checkpoint_s = -math.inf
        self.estimate = None
        self.actuators = None
        self.battery = None
        #: the coast on the gyro and the blind descent (firmware_model.control.degraded_flight)
        self.degraded = DegradedFlight()
        self.end_seen = False
        #: This end sent its goodbye (a stop signal); with ``end_seen`` the link is closed gracefully.
        self.said_goodbye = False
        self.errors: list[str] = []
        self.counters = {"ticks": 0, "decode_errors": 0, "stale_inputs": 0, "no_input_ticks": 0,
                         "skipped_sensor_msgs": 0, "backlog_samples_estimated": 0, "held_ticks": 0,
                         "blind_ticks": 0,
                         # ticks whose compute (batch received -> command ready) exceeded the tick,
                         # and of those the ones in which the OS took the CPU away (involuntary
                         # context switch of this thread) or the thread waited on a page fault
                         "deadline_misses": 0, "deadline_misses_preempted": 0,
                         "deadline_misses_page_faults": 0,
                         # ... and the ones while a QP rebuild was in progress (built in pieces between ticks)
                         "deadline_misses_during_rebuild": 0,
                         # ... the ones where it blocked (a voluntary switch: I/O, a full pipe)
                         "deadline_misses_blocked": 0,
                         # ... and the ones where it was never switched out yet ran less than half
                         # the tick's wall time: the host (hypervisor steal) or interrupts took it
                         "deadline_misses_not_running": 0}
        #: late ticks counted into ``counters`` and the first ones listed (foldquad_core.process_stats)
        self.deadlines = DeadlineMisses(self.counters)
        #: The collector's pauses while flying (foldquad_core.gc_pauses).
        self.gc_monitor = GcPauseMonitor()
        #: the loop thread's scheduling (policy, priorities, BLAS threads), set by main()
        self.scheduling: dict | None = None
        #: wall time by phase, s: "decode" is the batch's MAVLink decoding and dispatch alone; the
        #: onboard estimator on each sensor frame is "estimator", the work after each reply (sensor
        #: checks, the tick's bookkeeping, the next tick's preparation: it overlaps the SITL's step)
        #: "after_reply" (foldquad bench run's breakdown)
        self.profile_s = {"wait_and_receive": 0.0, "decode": 0.0, "estimator": 0.0, "control": 0.0,
                          "attitude_mpc": 0.0, "position_mpc": 0.0, "encode_send": 0.0, "after_reply": 0.0}
        self.last_t_us: int | None = None
        #: MAV_CMD_INJECT_FAILURE handler of the ground-station link (None with --scenario).
        self.failure_injector = None
        #: Checks of the raw sensors in HIL_SENSOR (firmware_model.sensor_health), or None.
        self.sensor_health = None
        #: GPS fixes and motion-capture poses decoded until the tick takes them (set in main).
        self.sensor_inbox: SensorInbox | None = None
        #: This tick's typed measurements (foldquad_core.messages.SensorFrame), taken before the
        #: controller step; ``on_sensor_frame(frame)`` is called with it when set (an estimator).
        self.sensor_frame = None
        self.on_sensor_frame = None
        #: The onboard EKF (firmware_model.estimation.onboard.OnboardEstimator) the controller flies
        #: on instead of the SITL's ODOMETRY (--estimator ekf), or None.
        self.onboard = None

    def _tick(self, t_us: int, t_batch: float, imu=None) -> list:
        """Run the controller for sensor time ``t_us``; return the reply messages."""
        ctrl = self.ctrl
        t0 = time.perf_counter()
        t_s = t_us * 1e-6
        if self.control_every > 1 and self._held is not None and (t_us // self.tick_us) % self.control_every:
            return self._hold(t_us, t_batch)
        self.logic.observe(self.estimate, self.actuators, self.battery)
        self.logic.before_tick(t_s)
        est, act = self.estimate, self.actuators
        blind = self.logic.blind_descent
        if not blind:
            self.degraded.end_blind()
        if blind and imu is not None and est is not None and act is not None:
            cmd = self.degraded.blind_step(ctrl, t_us, imu, est, act, self.logic.on_blind_touchdown)
            self.counters["blind_ticks"] += 1
            if "blind" not in self.models:
                self.models.append("blind")
            compute_us = (time.perf_counter() - t_batch) * 1e6
            self.compute_hist_us.add(compute_us)
            if compute_us > self.tick_us:
                self._count_deadline_miss(compute_us, t_us)
            if self.flight_log is not None:
                nan3 = (math.nan,) * 3
                row = (t_us, *nan3, *nan3, *self.degraded.blind_reference_euler_rad, cmd.thrust_n, *cmd.torque_nm,
                       math.nan, math.nan, compute_us, self.flight_log.label("model", "blind"), *self._mode_fields(),
                       *nan3, *nan3)
                self.flight_log.append(row)
                self._last_row = row
        elif est is None or act is None:
            # nothing to fly on yet: answer with the safe command so lockstep goes on
            self.counters["no_input_ticks"] += 1
            cmd = hc.initial_command(ctrl.servo_targets_rad, t_us)
        else:
            new_est = self.degraded.note_estimate(est, imu, self.tick_us * 1e-6)
            if est.time_us != t_us or act.time_us != t_us:
                self.counters["stale_inputs"] += 1
                # a new but late-stamped estimate (sensor latency) is flown as it is; only an
                # estimate that did not come again is coasted on the gyro
                est = (dataclasses.replace(est, time_us=t_us) if new_est
                       else self.degraded.coasted(est, t_us, imu, self.last_t_us))
            cmd = ctrl.step(est, act)
            # the rest of this tick (flight logic, log row, statistics) changes nothing in the
            # reply: _finish_tick runs it, after the reply has left (handle's ``send``)
            self._tail = (t_s, t_us, t_batch, cmd, est)
        t1 = time.perf_counter()
        self.profile_s["control"] += t1 - t0
        self.counters["ticks"] += 1
        self.last_t_us = t_us
        if self.sim_clock is not None:
            self.sim_clock.t_us = t_us
        out = []
        if self.failure_injector is not None:
            # accepted MAV_CMD_INJECT_FAILUREs go to the SITL before this tick's reply, so
            # they apply from the next physics step (docs/mavlink.md, "Failure injection")
            for f in self.failure_injector.drain():
                out.append(hc.encode_inject_failure(int(f.unit), int(f.type), f.instance))
        if self.report_compute:
            out.append(mav.MAVLink_named_value_float_message(
                (t_us // 1000) & 0xFFFFFFFF, b"cpu_us", (t1 - t_batch) * 1e6))
        cmd = ActuatorCommand(t_us, cmd.torque_nm, cmd.thrust_n, cmd.arm_angle_targets_rad, cmd.armed)
        if est is not None and act is not None:
            self._held = cmd
        out.append(hc.encode_actuator_controls(cmd, self.scaling, lockstep=not self.realtime))
        self._reply_ready_s = time.perf_counter()
        return out

    def _after_reply(self, imu, late_frame: bool) -> None:
        """What follows a tick's reply: the raw-sensor checks of its HIL_SENSOR, the tick's
        bookkeeping (:meth:`_finish_tick`), when nothing flew on it its sensor frame, and the
        controller's work ahead for the next tick (:meth:`FlightController.prepare_next_tick`).

        The sensor checks are read only by the ground-station side (pre-arm check, SYS_STATUS),
        which runs after the tick, so they need not delay the reply."""
        if self.sensor_health is not None:
            est = self.estimate
            self.sensor_health.update(imu, None if est is None else float(est.position_ned_m[2]))
        self._finish_tick()
        if late_frame:
            self.sensor_frame = self.sensor_inbox.take(imu, self.actuators, imu.time_us)
        # the next step's work that needs only this tick's state, made while the SITL steps
        self.ctrl.prepare_next_tick()

    def _finish_tick(self) -> None:
        """The part of a controlled tick that no reply depends on: the flight logic's
        ``after_tick`` (land detector, failsafes, mission, formation), the log row and the
        compute-time statistics. ``handle`` runs it after the tick's reply has been sent, so in
        lockstep it overlaps the SITL's physics instead of delaying the reply; the next tick
        starts only after it (the logic's state at every tick is what it was)."""
        tail = self._tail
        if tail is None:
            return
        self._tail = None
        t_s, t_us, t_batch, cmd, est = tail
        t0 = time.perf_counter()
        # the compute time is the command's: receipt of the batch -> the reply ready (t_batch -> _tick's end)
        compute_us = (self._reply_ready_s - t_batch) * 1e6
        if not (all_finite(cmd.torque_nm) and math.isfinite(cmd.thrust_n)):
            self.errors.append(f"t={t_s:.2f}s: non-finite command from the controller")
        self.logic.after_tick(t_s)
        tel = self.ctrl.last
        if tel.model not in self.models:
            self.models.append(tel.model)
        self.profile_s["attitude_mpc"] += tel.attitude_solve_us * 1e-6
        if math.isfinite(tel.position_solve_us):
            self.profile_s["position_mpc"] += tel.position_solve_us * 1e-6
        self.compute_hist_us.add(compute_us)
        if compute_us > self.tick_us:
            self._count_deadline_miss(compute_us, t_us)
        if self.flight_log is not None:
            row = (t_us, *tel.reference_position_ned_m, *tel.reference_velocity_ned_m_s,
                   *tel.reference_euler_rad, cmd.thrust_n, *cmd.torque_nm,
                   tel.attitude_solve_us, tel.position_solve_us, compute_us,
                   self.flight_log.label("model", tel.model), *self._mode_fields(),
                   *est.position_ned_m, *quaternion_to_euler(*est.quaternion_wxyz))
            self.flight_log.append(row)
            self._last_row = row
        self.profile_s["control"] += time.perf_counter() - t0

    def _mode_fields(self) -> tuple[float, float]:
        """The log's ``flight_mode`` (label index of the logic's mode name) and ``armed``
        (1/0) of this tick."""
        return self.flight_log.label("flight_mode", self.logic.flight_mode), (1.0 if self.ctrl.armed else 0.0)

    def _hold(self, t_us: int, t_batch: float) -> list:
        """A tick between two control steps of a slower loop: the held command, re-stamped."""
        h = self._held
        self.counters["ticks"] += 1
        self.counters["held_ticks"] += 1
        self.last_t_us = t_us
        if self.sim_clock is not None:
            self.sim_clock.t_us = t_us
        out = []
        if self.report_compute:
            out.append(mav.MAVLink_named_value_float_message(
                (t_us // 1000) & 0xFFFFFFFF, b"cpu_us", (time.perf_counter() - t_batch) * 1e6))
        cmd = ActuatorCommand(t_us, h.torque_nm, h.thrust_n, h.arm_angle_targets_rad, h.armed)
        if self._last_row is not None and self.flight_log is not None:
            # the log says what was commanded at this tick: the held command, no solve, no compute time
            prev = self._last_row
            self.flight_log.append((t_us, *prev[1:14], math.nan, math.nan, math.nan, *prev[17:]))
        out.append(hc.encode_actuator_controls(cmd, self.scaling, lockstep=not self.realtime))
        return out

    def _take_sensor_frame(self, imu) -> None:
        """This HIL_SENSOR's frame from the inbox (with the measurements received before it) and,
        with the onboard EKF, the estimate it gives."""
        self.sensor_frame = self.sensor_inbox.take(imu, self.actuators, imu.time_us)
        if self.on_sensor_frame is not None:
            self.on_sensor_frame(self.sensor_frame)
        if self.onboard is not None:
            act = self.actuators
            est = self.onboard.step(self.sensor_frame, None if act is None else act.motor_thrust_n)
            ekf = self.onboard.ekf
            # what is still trusted cannot hold an estimate: it is not renewed, and the
            # stale-estimate failsafe (blind descent and land) takes over
            if not ekf.ready() or ekf.can_hold_estimate():
                self.estimate = est
            degraded = self.onboard.take_degraded()
            if degraded is not None:
                self.logic.on_estimator_degraded(*degraded)

    def _count_deadline_miss(self, compute_us: float, t_us: int) -> None:
        self.deadlines.count(compute_us, t_us, self.gcs is not None and self.gcs.rebuild_running)

    def handle(self, msgs: list, t_batch: float, send: Callable[[list], None] | None = None) -> list:
        """Process one received batch; return the replies to send (in order).

        With ``send``, the replies up to the batch's last tick are handed to it as soon as that
        tick's command is ready, before the tick's bookkeeping (:meth:`_finish_tick`), and only
        what is left is returned (normally nothing). Without it every reply is returned; the
        messages, their order and everything the process records are the same either way.
        """
        self.deadlines.start_batch(self.realtime)
        t0 = time.perf_counter()
        replies: list = []
        sensors = [i for i, m in enumerate(msgs) if type(m).id == mav.MAVLINK_MSG_ID_HIL_SENSOR]
        answer = set(sensors[-1:]) if self.realtime else set(sensors)
        last_answered = sensors[-1] if sensors else -1
        self.counters["skipped_sensor_msgs"] += len(sensors) - len(answer)
        decode_s = estimator_s = after_s = 0.0
        perf = time.perf_counter
        for i, m in enumerate(msgs):
            mid = type(m).id   # not m.id: HIL_SENSOR has a field called id
            try:
                if mid == mav.MAVLINK_MSG_ID_ODOMETRY:
                    if self.onboard is None:       # with the onboard EKF the SITL's ODOMETRY is not flown
                        self.estimate = hc.decode_odometry(m)
                elif mid == mav.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS:
                    self.actuators = hc.decode_actuator_status(m)
                elif mid == mav.MAVLINK_MSG_ID_BATTERY_STATUS:
                    self.battery = hc.decode_battery_status(
                        m, 0 if self.estimate is None else int(self.estimate.time_us))
                elif mid == mav.MAVLINK_MSG_ID_HEARTBEAT:
                    if m.system_status == mav.MAV_STATE_POWEROFF:
                        self.end_seen = True
                elif mid == mav.MAVLINK_MSG_ID_SYSTEM_TIME:
                    if m.time_unix_usec > 0:
                        self.peer_start_unix_s = m.time_unix_usec * 1e-6
                elif mid in _MEASUREMENT_IDS:
                    if self.sensor_inbox is not None:
                        self.sensor_inbox.offer(m)   # decodes, refuses and counts bad ones itself
                elif mid == mav.MAVLINK_MSG_ID_HIL_SENSOR and i in answer:
                    imu = hc.decode_hil_sensor(m)
                    # nothing flies on the frame (no onboard estimator, no listener): it is taken
                    # after the tick's reply, with the same inputs, instead of before it
                    late_frame = self.sensor_inbox is not None and self.onboard is None \
                        and self.on_sensor_frame is None
                    if self.sensor_inbox is not None and not late_frame:
                        t_e = perf()
                        self._take_sensor_frame(imu)
                        estimator_s += perf() - t_e
                    decode_s += perf() - t0
                    # a sample with a sensor off (injected fault: its fields NaN) still drives
                    # the clock, but the blind descent flies only on complete IMU/baro samples
                    complete = (imu.fields_updated is None or imu.fields_updated & _IMU_BARO_FIELDS
                                == _IMU_BARO_FIELDS)
                    replies.extend(self._tick(imu.time_us, t_batch, imu if complete else None))
                    if send is not None and i == last_answered and replies:
                        out, replies = replies, []
                        try:
                            send(out)   # the reply leaves before this tick's bookkeeping
                        finally:
                            t_a = perf()
                            self._after_reply(imu, late_frame)
                            after_s += perf() - t_a
                    else:
                        t_a = perf()
                        self._after_reply(imu, late_frame)
                        after_s += perf() - t_a
                    t0 = perf()
                elif mid == mav.MAVLINK_MSG_ID_HIL_SENSOR and self.onboard is not None \
                        and self.sensor_inbox is not None:
                    # a sample of the backlog that gets no answer (--realtime after a stall): the
                    # EKF still takes it, as a flight controller's IMU driver buffers every sample;
                    # without it the filter would predict over the gap with one sample and the
                    # gyro's checks would see the rotation it missed as a gyro fault
                    backlog_imu = hc.decode_hil_sensor(m)
                    t_e = perf()
                    self._take_sensor_frame(backlog_imu)
                    estimator_s += perf() - t_e
                    self.counters["backlog_samples_estimated"] += 1
            except hc.HilDecodeError as exc:
                self.counters["decode_errors"] += 1
                if self.counters["decode_errors"] <= 5:
                    print(f"foldquad-fc: dropped a message: {exc}", file=sys.stderr)
        prof = self.profile_s
        prof["decode"] += decode_s + perf() - t0 - estimator_s
        prof["estimator"] += estimator_s
        prof["after_reply"] += after_s
        return replies

    def open_log(self, log_dir: Path) -> None:
        """Start the flight record in ``log_dir`` (and the ground-station ``gcs.tlog``)."""
        log_dir.mkdir(parents=True, exist_ok=True)
        self.log_dir = log_dir
        if self.gcs is not None:
            from firmware_model.mavlink.tlog import TLOG_FILE
            self.gcs.open_tlog(log_dir / TLOG_FILE)
        self.flight_log = FlightLogWriter(
            log_dir / FC_LOG_FILE, FC_COLUMNS, label_columns=("model", "flight_mode"),
            metadata={"process": "foldquad-fc", "tick_us": self.tick_us, "model_mode": self.ctrl.model_mode,
                      "controller": self.ctrl.controller, "mode": "realtime" if self.realtime else "lockstep"})

    def _flush_log_if_due(self) -> None:
        """The log's completed rows once per flush interval, a summary checkpoint at most every
        SUMMARY_CHECKPOINT_S (:func:`foldquad_core.flight_log.flush_with_checkpoint`)."""
        self._last_checkpoint_s = flush_with_checkpoint(self.flight_log, self._last_checkpoint_s,
                                                        lambda: self.write_summary(final=False))

    def first_messages(self, stream: MavlinkStream, timeout_s: float = FIRST_MESSAGE_TIMEOUT_S) -> list:
        """Wait for the SITL's first batch (it starts with SYSTEM_TIME); [] on timeout or stop."""
        deadline = time.monotonic() + timeout_s
        while not self.stop.requested:
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                return []
            msgs = stream.recv_messages(min(remaining, IDLE_WAIT_S))
            if msgs:
                for m in msgs:
                    if type(m).id == mav.MAVLINK_MSG_ID_SYSTEM_TIME and m.time_unix_usec > 0:
                        self.peer_start_unix_s = m.time_unix_usec * 1e-6
                return msgs
        return []

    def run(self, stream: MavlinkStream, first: list | None = None) -> None:
        """Serve until the link closes or a stop is requested (then say goodbye to the SITL).

        LinkClosedError is swallowed: ``end_seen`` tells a goodbye from a vanished SITL.
        ``first`` is a batch already received (see :meth:`first_messages`).
        """
        prof = self.profile_s
        self._stream = stream
        wait_s = IDLE_WAIT_S if self.gcs is None else GCS_POLL_WAIT_S

        def send(replies: list) -> None:
            t2 = time.perf_counter()
            stream.send(*replies)
            prof["encode_send"] += time.perf_counter() - t2
        pending = first or []
        t_start = self._t_start = time.perf_counter()
        try:
            while not self.stop.requested:
                t0 = time.perf_counter()
                if pending:
                    msgs, pending = pending, []
                else:
                    due = self.flight_log.seconds_until_due() if self.flight_log is not None else math.inf
                    msgs = stream.recv_messages(max(0.0, min(wait_s, due)))
                t1 = time.perf_counter()
                prof["wait_and_receive"] += t1 - t0
                if not msgs:
                    self._flush_log_if_due()
                    if self.gcs is not None:
                        # waiting for HIL input: the next tick may be due any moment, no rebuilds now
                        self.gcs.poll(deferred_work=False)
                    continue
                replies = self.handle(msgs, t1, send)
                if replies:
                    send(replies)
                self._flush_log_if_due()
                if self.gcs is not None:
                    # after the reply, so the ground station never delays the lockstep answer
                    t3 = time.perf_counter()
                    self.gcs.poll()
                    prof["gcs_link"] = prof.get("gcs_link", 0.0) + time.perf_counter() - t3
            self.end_reason = f"stopped by {self.stop.signal_name}"
            try:
                stream.send(hc.encode_heartbeat(system_status=mav.MAV_STATE_POWEROFF))   # goodbye
                self.said_goodbye = True
            except LinkClosedError:
                pass
        except LinkClosedError:
            self.end_reason = "the SITL left" if self.end_seen else "the SITL vanished"
        finally:
            self.wall_time_s = time.perf_counter() - t_start

    @property
    def last_t_s(self) -> float | None:
        """Simulation time of the last answered tick, s."""
        return None if self.last_t_us is None else self.last_t_us * 1e-6

    def summary(self, final: bool = True) -> dict:
        ctrl = self.ctrl
        t_end = 0.0 if self.last_t_us is None else (self.last_t_us + self.tick_us) * 1e-6
        segments = [dict(seg) for seg in self.logic.finish(t_end)]
        cu = self.compute_hist_us
        p50, p99 = cu.percentile(50), cu.percentile(99)
        return {
            "final": final,
            "end": self.end_reason,
            "ticks": self.counters["ticks"],
            "last_tick_t_s": self.last_t_s,
            "end_of_run_seen": self.end_seen,
            "counters": dict(self.counters),
            "measurements": None if self.sensor_inbox is None else self.sensor_inbox.summary(),
            "estimator": _estimator_summary(self.onboard),
            "deadline_miss_list": list(self.deadlines.listed),
            "formation_segments": segments,
            "waypoints_total": self.logic.waypoints_total,
            "waypoints_reached": len(self.logic.reached),
            # the scenario driver's own arming (later than 0 while the EKF converges); the
            # commander's flights are evaluated from the mission's start instead (log_merge)
            "armed_at_s": float(self.logic.armed_at_s),
            "attitude_failures": int(ctrl.law.solver_failures[0]),
            "position_failures": int(ctrl.law.solver_failures[1]),
            "errors": self.errors,
            "failsafe_events": list(self.logic.failsafe_events),
            "battery": None if self.battery is None else {
                "voltage_v": round(self.battery.voltage_v, 3), "current_a": round(self.battery.current_a, 3),
                "remaining": round(self.battery.remaining, 4), "consumed_mah": round(self.battery.consumed_mah, 1)},
            "failures_detected": [{"t_s": round(t, 6), "text": x} for t, x in ctrl.failure_notices],
            "motor_detector": dict(ctrl.motor_detector.counters),
            "fd_attitude_trips": ctrl.attitude_detector.trips,
            "faults_injected": ([] if self.failure_injector is None else
                                [{"t_s": round(t, 6), "fault": x} for t, x in self.failure_injector.injected]),
            "models": self.models,
            "model_mode": ctrl.model_mode,
            "controller": ctrl.controller,
            "compute_p50_us": None if p50 is None else round(p50, 2),
            "compute_p99_us": None if p99 is None else round(p99, 2),
            "compute_max_us": round(cu.max, 2) if cu.count else None,
            "wall_time_s": round(self.wall_time_s if final or self._t_start is None
                                 else time.perf_counter() - self._t_start, 4),
            "log": None if self.flight_log is None else {
                "file": FC_LOG_FILE, "rows_written": self.flight_log.rows_written,
                "batches_written": self.flight_log.batches_written},
            "profile_s": {k: round(v, 4) for k, v in self.profile_s.items()},
            "peak_rss_mb": peak_rss_mb(),
            "gc": self.gc_monitor.summary(),
            "scheduling": self.scheduling,
            # HIL receive waits whose spin lost the CPU to another process (then slept in select)
            "hil_spin_yields_lost": None if self._stream is None else self._stream.spin_yields_lost,
            # exceptions counted (not raised) per ground-station message type / poll step
            "handler_errors": {} if self.gcs is None else dict(self.gcs.handler_errors),
            **({} if self.gcs is None else {"gcs_link": self.gcs.summary()}),
            # emulated ground-station radios: per link and direction what was dropped, delayed, duplicated
            "gcs_impairment": self.gcs.impairment_summary() if self.gcs is not None else None,
        }

    def write_summary(self, final: bool) -> None:
        """``fc_summary.json`` in the log folder, atomically (a checkpoint unless ``final``)."""
        if self.log_dir is not None:
            write_json_atomic(self.log_dir / FC_SUMMARY_FILE, self.summary(final=final))

    def close(self) -> None:
        """Flush and close the log, write the final summary."""
        if self.flight_log is not None:
            self.flight_log.close()
        self.write_summary(final=True)


def build_parser() -> argparse.ArgumentParser:
    shared = shared_options(config=(str(SITL_CONFIG_FILE), "link YAML (configs/sitl.yaml)"),
                            instance="connect to port 4560 + instance")
    p = OneLineParser(prog="foldquad-fc", description=__doc__.splitlines()[0], parents=[shared, estimator_options()])
    p.add_argument("--scenario", default=None,
                   help="scenario name in configs/scenarios or a YAML path (default: none, fly from a "
                        "ground station over MAVLink UDP, configs/gcs.yaml)")
    p.add_argument("--gcs-config", default=None, help="ground-station link and vehicle parameter YAML: links, "
                                                      "commander, failsafe (default configs/gcs.yaml; its failsafe "
                                                      "and commander sections apply with --scenario too)")
    p.add_argument("--mode", choices=arg_choices(AttitudeMpcTuning, "model_mode"),
                   help="attitude-MPC model mode (default: tuning)")
    p.add_argument("--controller", choices=CONTROLLER_NAMES,
                   help="the controller that flies (default: configs/tuning/controller.yaml)")
    add_priority_options(p)
    p.add_argument("--realtime", action="store_true", help="answer only the newest HIL_SENSOR; no lockstep flag")
    p.add_argument("--report-compute", action="store_true", help="send NAMED_VALUE_FLOAT cpu_us per tick")
    p.add_argument("--log-dir", "--out", dest="log_dir", default=None,
                   help="folder of the flight record (fc_log.arrows, fc_summary.json, gcs.tlog; default the "
                        "SITL's runs/vehicle-<UTC start time>[-instance])")
    p.add_argument("--duration-s", type=DURATION_S, help="override the scenario duration (with --scenario; "
                                                         "the run itself lasts as long as the SITL's)")
    p.add_argument("--target", help="flight-computer target profile (configs/targets.yaml): the controller "
                                    "runs at its loop_rate_hz; give the SITL the same --target for its delays")
    p.add_argument("--targets-file", default=str(TARGETS_FILE), help="target profiles YAML")
    p.add_argument("--bus-latency-ms", type=_bus_latency_ms, metavar="MS",
                   help="the loop's known bus latency (mean sensor + actuator, ms), added to the delay the "
                        "cascade compensates (MPC_DELAY_MS; default: the --target profile's, else 0)")
    p.add_argument("--signing-passphrase-file", metavar="FILE",
                   help="MAVLink 2 signing on the ground-station links: key = SHA-256 of the file's first line "
                        "(as MAVProxy's 'signing key PASSPHRASE'); timestamps persist in FILE.signing-state.json")
    p.add_argument("--insecure", action="store_true",
                   help="allow a non-loopback links.bind_host without --signing-passphrase-file")
    p.add_argument("--gcs-impairment", metavar="SPEC",
                   help="emulate a radio on both directions of every ground-station link, e.g. "
                        "loss=0.1,latency_ms=50,jitter_ms=20,dup=0.01,reorder=0.05,baud=57600 (replaces the "
                        "impairment section of configs/gcs.yaml; 'none' = perfect links)")
    p.add_argument("--seed", type=SEED, default=0, help="seed of the ground-station link impairment (default 0)")
    return p


def _tuning_for_loop(tuning: ControllerTuning, loop_rate_hz: int) -> ControllerTuning:
    """The attitude MPC rebuilt for a slower loop: its step is 1/loop rate (horizons and per-step
    limits as tuned)."""
    return dataclasses.replace(tuning, attitude=dataclasses.replace(tuning.attitude,
                                                                   sample_time_s=1.0 / loop_rate_hz))


def _estimator_summary(onboard) -> dict:
    """fc_summary.json's ``estimator``: kind, aiding, rejections, trust, events and the EKF's cost per tick."""
    if onboard is None:
        return {"kind": "truth"}
    return onboard.report()


def _wire_estimator(fc: "FcProcess", kind: str, aiding: str, airframe, start_position_ned_m, hil_rate_hz: int,
                    report, home=None) -> None:
    """``--estimator ekf``: the controller flies on the onboard EKF, fed FcProcess.sensor_frame each tick;
    a sensor it stops trusting gets one STATUSTEXT (``report``) and its SYS_STATUS health bit cleared."""
    if kind != "ekf":
        return
    from firmware_model.estimation.onboard import OnboardEstimator

    def on_text(text: str) -> None:
        report(text)

    onboard = OnboardEstimator.build(airframe, aiding, start_position_ned_m, 1.0 / hil_rate_hz, report=on_text,
                                     home=home)
    health_names = ("gyro", "accel", "mag", "baro", "gps")
    chained = onboard.ekf.on_event

    def on_event(sensor: str, change: str, t_us: int, reason: str) -> None:
        chained(sensor, change, t_us, reason)
        if fc.sensor_health is not None and sensor in health_names:
            fc.sensor_health.set_estimator_verdict(sensor, reason or "EKF" if change == "distrusted" else None)

    onboard.ekf.on_event = on_event
    fc.onboard = onboard


def _bus_latency_ms(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number (ms)") from None
    if not (math.isfinite(v) and 0.0 <= v <= 200.0):
        raise argparse.ArgumentTypeError(f"{text!r} must be in [0, 200] ms")
    return v


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    limit_blas_threads(1)   # small matrices: a second BLAS thread only costs (process_priority.py)
    apply_priority_options(args, "foldquad-fc")
    stop = StopSignals().install()
    gcs = None
    try:
        link, link_root = load_link_config(args.config)
        airframe = load_airframe()
        tuning = ControllerTuning.load(model_mode=args.mode, controller=args.controller)
        control_every, loop_rate = 1, link.hil_rate_hz
        if args.target is not None:
            target = select_target(args.target, args.targets_file)
            control_every = check_loop_rate(target, link.hil_rate_hz, args.targets_file)
            loop_rate = target.loop_rate_hz
            if control_every > 1:
                tuning = _tuning_for_loop(tuning, loop_rate)
            if target.compute_time_scale > 0:
                args.report_compute = True   # the SITL delays each command by the scaled compute time
        bus_ms = args.bus_latency_ms
        if bus_ms is None:
            bus_ms = 0.0
            if args.target is not None:
                bus_ms = target.sensor_latency.mean_ms + target.actuator_latency.mean_ms
        tuning = with_bus_delay(tuning, bus_ms)
        if args.scenario is not None and args.gcs_impairment is not None:
            raise ValueError("--gcs-impairment: a --scenario run has no ground-station links")
        if args.scenario is not None:
            # only a scenario run needs these (start-up: ~10 ms of imports the ground-station run skips)
            from firmware_model.mission.scenario_driver import ScenarioDriver
            from foldquad_core.scenario import load_scenario
            scenario = load_scenario(args.scenario, airframe.formation_names)
            if scenario.airframe != "foldquad":
                airframe = load_airframe(scenario.airframe)
            if args.duration_s is not None:
                scenario = dataclasses.replace(scenario, duration_s=args.duration_s)
            check_scaling_against(link, airframe.max_total_thrust_n, tuning.attitude.torque_limit_nm)
            ctrl = FlightController(airframe, tuning, loop_rate, scenario.initial_formation,
                                    failure_config=load_failure_detector_config())
            # the vehicle's failsafe parameters and flight tasks, as a ground-station run reads them
            commander_config = load_commander_config(args.gcs_config or GCS_CONFIG_FILE)
            logic = ScenarioDriver(scenario, ctrl, commander_config.failsafe, commander_config.tasks)
        else:
            check_scaling_against(link, airframe.max_total_thrust_n, tuning.attitude.torque_limit_nm)
            ctrl = FlightController(airframe, tuning, loop_rate, airframe.formation_names[0],
                                    failure_config=load_failure_detector_config())
            from firmware_model.ground_station import build_ground_station   # only flown from a ground station
            logic, gcs, sim_clock = build_ground_station(ctrl, airframe.formation_names, args)
        fc = FcProcess(ctrl, logic, link.scaling, realtime=args.realtime, report_compute=args.report_compute,
                       tick_us=link.tick_us, gcs=gcs, control_every=control_every, stop=stop)
        sitl_home = hc.home_from_section(link_root.section("sitl").section("home"))
        fc.sensor_inbox = SensorInbox(sitl_home)
        if args.scenario is not None:
            kind = args.estimator or scenario.estimator
            aiding = args.aiding or scenario.aiding
            start = scenario.start_position_ned_m
            report = lambda text: print(f"foldquad-fc: {text}", file=sys.stderr, flush=True)  # noqa: E731
        else:
            kind, aiding, start = args.estimator or "ekf", args.aiding or "mocap", (0.0, 0.0, 0.0)
            from foldquad_core.px4_vocabulary import Severity as _Sev
            report = lambda text: logic.report(  # noqa: E731
                text, _Sev.CRITICAL if "no longer trusted" in text else _Sev.INFO)
        fc.sensor_health = SensorHealthMonitor(report=lambda text: print(f"foldquad-fc: {text}", file=sys.stderr,
                                                                         flush=True))
        if gcs is not None:
            fc.sim_clock = sim_clock
            fc.failure_injector = gcs.failure_injector
            fc.sensor_health = logic.sensor_health
            for sentence in gcs.port_sentences():
                print(f"foldquad-fc: {sentence}", file=sys.stderr, flush=True)
        # the local frame's place on the earth with motion capture (with GPS: the EKF's first good fix)
        _wire_estimator(fc, kind, aiding, airframe, start, link.hil_rate_hz, report,
                        home=logic.home if gcs is not None else sitl_home)
        if gcs is None:
            logic.attach_estimator(fc.onboard)   # GPS-aided: arms once the EKF has its origin
        if gcs is not None:
            logic.estimator = fc.onboard        # ESTIMATOR_STATUS (firmware_model/mavlink/telemetry_streams.py)
            if fc.onboard is not None:          # the EKF's EKF2_* parameters join the registry
                from firmware_model.parameters import build_registry
                gcs.registry = build_registry(ctrl, logic, gcs, gcs.failure_injector, estimator=fc.onboard)
        warm_up_flight_log()   # pyarrow's first-use costs now, not in the first ticks
        port = hil_port(args.instance)
        sock = connect_with_retry(link.bind_address, port, link.connect_timeout_s)
    except StopRequested as exc:
        if gcs is not None:
            gcs.close()
        print(f"foldquad-fc: {exc} before the SITL connected", file=sys.stderr)
        return 0
    except TimeoutError as exc:   # before OSError: a TimeoutError is one
        if gcs is not None:
            gcs.close()
        print(f"foldquad-fc: {exc}", file=sys.stderr)
        return EXIT_PEER_LOST
    except (*BAD_VALUE_ERRORS, OSError) as exc:   # OSError: a GCS port already taken
        if gcs is not None:
            gcs.close()
        return usage_error("foldquad-fc", exc)
    with stop.deferred():   # from here a stop signal ends the flight cleanly
        print(f"foldquad-fc: connected to {link.bind_address}:{port}", file=sys.stderr, flush=True)
        # no busy-wait under a real-time policy: it would starve the other tasks of this core
        spin_s = 0.0 if realtime_priority_in_force() else link.spin_s
        fc.scheduling = scheduling_in_force()
        # HIL_STATE_QUATERNION (ground truth) is not among them: the controller never flies on
        # it, and the framer drops (counts) a message it does not expect without decoding it
        # the per-tick ODOMETRY, ACTUATOR_OUTPUT_STATUS and HIL_SENSOR are read from their unpacked
        # payloads, no message objects (codec.RECORD_IDS; the decoders take either)
        stream = MavlinkStream(sock, src_system=1, src_component=1, spin_s=spin_s, name="fc", records=hc.RECORD_IDS,
                               expected_msg_ids={mav.MAVLINK_MSG_ID_HEARTBEAT, mav.MAVLINK_MSG_ID_HIL_SENSOR,
                                                 mav.MAVLINK_MSG_ID_ODOMETRY,
                                                 mav.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS,
                                                 mav.MAVLINK_MSG_ID_BATTERY_STATUS,
                                                 mav.MAVLINK_MSG_ID_SYSTEM_TIME, *_MEASUREMENT_IDS})
        try:
            closed = False
            try:
                first = fc.first_messages(stream)
            except LinkClosedError:
                first, closed = [], True
            if args.log_dir:
                log_dir = Path(args.log_dir)
            else:
                log_dir = vehicle_log_dir(fc.peer_start_unix_s or time.time(), args.instance)
            fc.open_log(log_dir)
            if closed:
                fc.end_reason = "the SITL vanished"
            else:
                freeze_startup_heap()   # start-up's objects out of the collector's walks (gc_pauses.py)
                fc.gc_monitor.install()
                fc.run(stream, first)
        finally:
            stop.hold()   # a second Ctrl-C while the logs close must not cut them short
            if gcs is not None:
                gcs.close()
            # after a goodbye either way, until the SITL's EOF (MavlinkStream.close): closing on its
            # unread batches (real time) would reset the link and could discard our goodbye
            stream.close(GOODBYE_DRAIN_S if (fc.said_goodbye or fc.end_seen) else 0.0)
            fc.close()
    t = "-" if fc.last_t_s is None else f"{fc.last_t_s:.2f} s"
    if stop.requested and fc.end_reason and fc.end_reason.startswith("stopped"):
        print(f"foldquad-fc: {fc.end_reason} at t = {t}; flight record in {fc.log_dir}", file=sys.stderr)
        return 0
    if not fc.end_seen:
        print(f"foldquad-fc: the SITL closed the HIL link without the end-of-run heartbeat "
              f"(last tick t = {t})", file=sys.stderr)
        return EXIT_PEER_LOST
    print(f"foldquad-fc: the SITL left the HIL link at t = {t}; done, {fc.counters['ticks']} ticks",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
