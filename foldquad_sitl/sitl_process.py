"""``foldquad-sitl``: the plant as a PX4-style simulator process (TCP server of the HIL link).

Per HIL tick k (time t_k, default 100 Hz) it sends, in one ``send`` call, HEARTBEAT (1 Hz
of simulation time), ODOMETRY (the noisy estimate), ACTUATOR_OUTPUT_STATUS,
HIL_STATE_QUATERNION (at ``ground_truth_rate_hz``), the HIL_GPS fixes and motion-capture
VISION_POSITION_ESTIMATEs due at this tick (:mod:`foldquad_sitl.sensor_suite`: each at its
rate, after its latency) and HIL_SENSOR (last: it closes the
tick); it receives HIL_ACTUATOR_CONTROLS, decoded by the single saturation point
:func:`foldquad_core.hil.codec.decode_actuator_controls` (clamps and rejections counted).

Modes (docs/mavlink.md, "Lockstep and real time"):

* **lockstep** (default): physics steps t_k → t_k+1 only after the reply to tick k.
  Freewheeling start until the first reply; a warning (once, naming the tick) after
  ``silence_warning_s`` without a reply, then it keeps waiting. ``--speed`` paces it
  (1 = real time, N, ``max``); while it runs, SIGUSR1 switches it to real time and SIGUSR2 to
  ``max`` (e.g. a take-off fast-forwarded, then real time). Hardware-like timing: ``--slowdown F`` makes each command
  take effect ``F ×`` the controller's reported compute time after t_k (the physics steps
  inside that delay keep the previous command); ``--latency-ms`` ± ``--actuator-jitter-ms`` adds a
  controller-to-actuator latency, ``--sensor-latency-ms`` ± ``--sensor-jitter-ms`` sends the
  controller the plant's state of that long ago, ``--target NAME`` takes them from a profile of
  ``configs/targets.yaml`` (``foldquad_sitl.hil_latency``).
* **real time** (``--realtime``): physics paced to the wall clock; at each tick the
  latest command that has arrived is applied. Tick jitter and late/missing replies are
  reported.

Lifetime (docs/mavlink.md, "Lifetime"): with ``--scenario`` or ``--duration-s`` a run lasts
that duration; started by hand without either, it runs until it is stopped — SIGINT,
SIGTERM or SIGHUP (the tick in progress ends, the log is flushed, exit 0 well within 2 s)
or the controller leaving: its HEARTBEAT with ``system_status`` MAV_STATE_POWEROFF (one
line "the controller left", exit 0) or its link closing without one (exit 4).

At its end (duration or stop signal) it sends a HEARTBEAT with ``system_status``
MAV_STATE_POWEROFF (the end-of-run marker the controller waits for) and closes the link.

Flight record, in ``--log-dir`` (default ``runs/vehicle-<UTC start time>/``, shared with the
controller, which learns the start time from the SYSTEM_TIME sent when it connects):
``sitl_log.arrows`` (per tick: truth, estimate, actuators, applied command, battery, tick wall
time; streamed while it flies, flushed at least once per wall second —
:mod:`foldquad_core.flight_log`) and ``sitl_summary.json`` (counters, timing), rewritten
atomically every 5 s of wall time with ``"final": false`` and at exit with ``"final": true``.

Failsafes (docs/failsafes.md): in real time the ESCs stop the motors after
``esc_timeout_ms`` without an actuator message; in lockstep the SITL gives up after
``lockstep_timeout_s`` without a reply; a depleted battery (:mod:`foldquad_sitl.battery`)
cuts the motors. Each is one ``failsafe: NAME at t=… s`` line on stderr and a record in
``sitl_summary.json`` ``failsafe_events``. BATTERY_STATUS goes to the controller at
``battery.status_rate_hz``.

Exit codes: 0 done (duration, stopped, the controller left); 2 config/usage error;
3 no controller connected; 4 (:data:`foldquad_core.hil.exit_codes.EXIT_PEER_LOST`) the
controller closed the link without the goodbye heartbeat; 5
(:data:`~foldquad_core.hil.exit_codes.EXIT_LOCKSTEP_TIMEOUT`) lockstep: no reply for
``lockstep_timeout_s``.
"""

from __future__ import annotations

import foldquad_core.one_blas_thread  # noqa: F401  (first, before numpy loads: it starts one BLAS thread)

import argparse
import math
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from foldquad_core.process_priority import (add_priority_options, apply_priority_options, limit_blas_threads,
                                            realtime_priority_in_force, scheduling_in_force)
from foldquad_core.gc_pauses import GcPauseMonitor, freeze_startup_heap
from foldquad_core.hil import codec as hc
from foldquad_core.airframe import Airframe, load_airframe
from foldquad_core.attitude import quaternion_to_euler
from foldquad_core.cli_options import (BAD_VALUE_ERRORS, DURATION_S, OneLineParser, shared_options,
                                      timing_from_args, timing_options, usage_error)
from foldquad_core.config import Section
from foldquad_core.geo import HomePosition
from foldquad_core.hil.stream import GOODBYE_DRAIN_S, LinkClosedError, MavlinkStream, accept, hil_port, listen
from foldquad_core.messages import ActuatorCommand
from foldquad_core.hil.exit_codes import EXIT_LOCKSTEP_TIMEOUT, EXIT_PEER_LOST
from foldquad_core.hil.link_config import SITL_CONFIG_FILE, LinkConfig, check_scaling_against, load_link_config
from foldquad_core.atomic_file import write_json_atomic
from foldquad_core.flight_log import flush_with_checkpoint, FlightLogWriter
from foldquad_core.flight_log import warm_up as warm_up_flight_log
from foldquad_core.log_folder import vehicle_log_dir
from foldquad_core.process_stats import peak_rss_mb
from foldquad_core.stop_signals import StopRequested, StopSignals
from foldquad_core.streaming_stats import LogHistogram, RunningStats
from foldquad_core.scenario import Scenario, load_scenario
from foldquad_core.faults import FaultRefused, make_fault
from foldquad_core.targets import TARGETS_FILE, LatencySpec
from foldquad_sitl.battery import Battery, BatteryConfig
from foldquad_sitl.fault_injection import FaultConfig, SitlFaults
from foldquad_sitl.hil_latency import ActuatorDelay, SensorDelayLine
from foldquad_sitl.hil_sensors import MagnetometerConfig
from foldquad_sitl.sensor_suite import SensorSuite, SensorSuiteConfig, load_sensor_suite_config
from foldquad_sitl.simulator import Simulator, SimulatorConfig

mav = hc.mavlink2
_ID_ODOMETRY, _ID_ACTUATOR_STATUS = mav.MAVLINK_MSG_ID_ODOMETRY, mav.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS
_ID_GROUND_TRUTH, _ID_HIL_GPS = mav.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, mav.MAVLINK_MSG_ID_HIL_GPS
_ID_VISION, _ID_HIL_SENSOR = mav.MAVLINK_MSG_ID_VISION_POSITION_ESTIMATE, mav.MAVLINK_MSG_ID_HIL_SENSOR
EXIT_NO_CONTROLLER = 3

#: Columns of ``sitl_log.arrows`` (one row per tick, t_k state before stepping).
SITL_COLUMNS = (
    "t_us", "x_m", "y_m", "z_m", "vx_m_s", "vy_m_s", "vz_m_s", "roll_rad", "pitch_rad", "yaw_rad",
    "p_rad_s", "q_rad_s", "r_rad_s", "est_x_m", "est_y_m", "est_z_m", "est_roll_rad", "est_pitch_rad",
    "est_yaw_rad", "applied_thrust_n", "applied_torque_x_nm", "applied_torque_y_nm", "applied_torque_z_nm",
    "motor_1_n", "motor_2_n", "motor_3_n", "motor_4_n", "arm_1_rad", "arm_2_rad", "arm_3_rad", "arm_4_rad",
    "reply_received", "battery_v", "battery_a", "battery_remaining", "motors_cut", "tick_wall_s",
)
SITL_LOG_FILE = "sitl_log.arrows"
SITL_SUMMARY_FILE = "sitl_summary.json"
#: Longest single wait inside a tick, s: a stop request or the peer leaving is seen this fast.
MAX_WAIT_SLICE_S = 0.2
#: NAMED_VALUE_FLOAT name of the controller's compute-time report (µs), sent just before
#: the HIL_ACTUATOR_CONTROLS it belongs to (docs/mavlink.md, "Compute-time report").
COMPUTE_REPORT_NAME = "cpu_us"


@dataclass(frozen=True)
class SitlConfig:
    """The ``sitl`` section of ``configs/sitl.yaml``.

    Attributes
    ----------
    physics_rate_hz : int
        RK4 rate; an integer multiple of the HIL tick.
    ground_truth_rate_hz : int
        HIL_STATE_QUATERNION rate; divides the HIL tick.
    speed_factor : float
        Lockstep pacing (1 = real time); ``math.inf`` = as fast as possible.
    silence_warning_s : float
        Lockstep: wall time without a reply before the (single) warning.
    freewheel_reply_wait_s : float
        Before the first reply: wall time to wait for the reply to a tick before stepping
        without it.
    home : HomePosition
        Origin of the NED frame for HIL_STATE_QUATERNION and HIL_GPS.
    sensors : SensorSuiteConfig
        The sections ``imu``, ``baro``, ``magnetometer``, ``gps``, ``mocap``
        (:mod:`foldquad_sitl.sensor_suite`).
    faults : FaultConfig
    esc_timeout_ms : float
        Real time: no actuator message for this long (wall time) and the ESCs stop the
        motors, as real ESCs do without a signal; they follow again on the next message.
    lockstep_timeout_s : float
        Lockstep: give up after this long (wall time) without the reply to a tick and exit
        with :data:`~foldquad_core.hil.exit_codes.EXIT_LOCKSTEP_TIMEOUT`.
    battery : BatteryConfig
    realtime_max_lag_ms : float
        Real time: when the SITL's own loop starts a tick more than this late, its process was
        held off (a frozen virtual machine, an overloaded host) or overran a tick itself. The simulated world then pauses
        for the lost wall time, instead of catching up in a burst of ticks that the controller,
        held off with it, could not answer: the pacing clock and the ESC timer move on by it.
        Counted as ``clock_pauses`` / ``paused_s`` in the summary.
    lockstep_pipeline : bool
        Lockstep with an actuator delay of at least one tick (``--latency-ms`` − jitter ≥ the
        tick; no command of tick k can act before t_k+1): step the physics t_k → t_k+1 and
        build tick k+1's messages while the controller computes its reply to tick k, instead
        of after it (:meth:`SitlServer.run_lockstep`). The flight is the same; a failure the
        controller forwards with its reply applies one tick later. False: one after the other.
    """

    physics_rate_hz: int
    ground_truth_rate_hz: int
    speed_factor: float
    silence_warning_s: float
    freewheel_reply_wait_s: float
    home: HomePosition
    sensors: SensorSuiteConfig = SensorSuiteConfig()
    faults: FaultConfig = FaultConfig()
    esc_timeout_ms: float = 100.0
    lockstep_timeout_s: float = 10.0
    battery: BatteryConfig = BatteryConfig()
    realtime_max_lag_ms: float = 20.0
    lockstep_pipeline: bool = True

    @property
    def magnetometer(self) -> MagnetometerConfig:
        """The ``magnetometer`` section (part of :attr:`sensors`)."""
        return self.sensors.magnetometer


def parse_speed(value: object, where: str = "--speed") -> float:
    """``1``, ``N`` (> 0) or ``max`` → factor (``math.inf`` for max)."""
    if isinstance(value, str) and value.strip().lower() == "max":
        return math.inf
    try:
        f = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ValueError(f"{where}: expected a number > 0 or 'max', got {value!r}") from None
    if not (math.isfinite(f) and f > 0.0):
        raise ValueError(f"{where}: expected a number > 0 or 'max', got {value!r}")
    return f


def load_sitl_config(root: Section, link: LinkConfig) -> SitlConfig:
    """Read and validate the ``sitl`` section (rates checked against the HIL tick)."""
    sec = root.section("sitl")
    sec.check_known(("physics_rate_hz", "ground_truth_rate_hz", "speed_factor", "silence_warning_s",
                     "freewheel_reply_wait_s", "home", "imu", "baro", "magnetometer", "gps", "mocap", "faults",
                     "esc_timeout_ms",
                     "lockstep_timeout_s", "battery", "realtime_max_lag_ms", "lockstep_pipeline"))
    phys = sec.int("physics_rate_hz", 1000, min=1, max=100_000)
    if phys % link.hil_rate_hz:
        raise sec.error("physics_rate_hz", phys, f"must be an integer multiple of link.hil_rate_hz "
                                                 f"({link.hil_rate_hz})")
    gt = sec.int("ground_truth_rate_hz", link.hil_rate_hz, min=1)
    if link.hil_rate_hz % gt:
        raise sec.error("ground_truth_rate_hz", gt, f"must divide link.hil_rate_hz ({link.hil_rate_hz})")
    raw_speed = sec.raw("speed_factor", 1)
    try:
        speed = parse_speed(raw_speed, "speed_factor")
    except ValueError as exc:
        raise sec.error("speed_factor", raw_speed, str(exc)) from None
    silence = sec.float("silence_warning_s", 1.0, min=0.0, min_exclusive=True)
    lockstep_timeout = sec.float("lockstep_timeout_s", 10.0, min=0.0, min_exclusive=True, max=3600.0)
    if lockstep_timeout <= silence:
        raise sec.error("lockstep_timeout_s", lockstep_timeout,
                        f"must exceed silence_warning_s ({silence} s): the warning comes first")
    battery = BatteryConfig.from_section(sec.section("battery", {}))
    if link.hil_rate_hz % battery.status_rate_hz:
        raise sec.error("battery.status_rate_hz", battery.status_rate_hz,
                        f"must divide link.hil_rate_hz ({link.hil_rate_hz})")
    return SitlConfig(
        physics_rate_hz=phys, ground_truth_rate_hz=gt, speed_factor=speed,
        silence_warning_s=silence,
        esc_timeout_ms=sec.float("esc_timeout_ms", 100.0, min=1.0, max=10_000.0),
        realtime_max_lag_ms=sec.float("realtime_max_lag_ms", 20.0, min=1.0, max=10_000.0),
        lockstep_timeout_s=lockstep_timeout, battery=battery,
        freewheel_reply_wait_s=sec.float("freewheel_reply_wait_s", 0.5, min=0.0),
        home=hc.home_from_section(sec.section("home")),
        sensors=load_sensor_suite_config(sec, link.hil_rate_hz),
        faults=_fault_config(sec.section("faults", {})),
        lockstep_pipeline=sec.bool("lockstep_pipeline", True),
    )


def _fault_config(sec: Section) -> FaultConfig:
    sec.check_known(("servo_slow_fraction",))
    return FaultConfig(servo_slow_fraction=sec.float("servo_slow_fraction", FaultConfig.servo_slow_fraction,
                                                     min=0.0, max=1.0, min_exclusive=True))


def estimate_noise_std(scenario: Scenario) -> hc.EstimateNoiseStd:
    n = scenario.estimate_noise
    return hc.EstimateNoiseStd((n.position_m,) * 3, (n.attitude_rad,) * 3, (n.velocity_m_s,) * 3,
                               (n.rate_rad_s,) * 3)


class LockstepTimeout(RuntimeError):
    """Lockstep: the controller did not answer a tick within ``lockstep_timeout_s`` (wall time)."""

    def __init__(self, tick: int, t_s: float, waited_s: float) -> None:
        super().__init__(f"no actuator reply for tick {tick} (t = {t_s:.2f} s) after {waited_s:.1f} s of wall "
                         f"time (lockstep_timeout_s): giving up")
        self.tick, self.t_s, self.waited_s = tick, t_s, waited_s


def _rounded(value: float | None) -> float | None:
    return None if value is None else round(value, 2)


def listening_sentence(address: str, port: int, n_ticks: int | None, tick_us: int, realtime: bool) -> str:
    """The start-up line, a plain sentence as PX4 prints its simulator's ("Waiting for simulator
    to accept connection on TCP port 4560"): where it waits, for how long it will fly, the tick."""
    pacing = "paced by the wall clock" if realtime else "in lockstep with the controller"
    length = "until stopped" if n_ticks is None else f"for {n_ticks} ticks ({n_ticks * tick_us / 1e6:g} s)"
    return (f"waiting for the controller on TCP {address}:{port}; the simulation runs {length} "
            f"in ticks of {tick_us / 1000:g} ms, {pacing}")


class SitlServer:
    """State and wiring of one SITL run (physics in :class:`Simulator`, wire in hil_codec).

    Parameters
    ----------
    link, config : LinkConfig, SitlConfig
    scenario : Scenario
        Start position, wind, estimate noise and initial formation.
    airframe : Airframe
        The true airframe (the plant; ``--true-airframe``).
    mixer_airframe : Airframe, optional
        The airframe the board is configured with (the mixer allocates with it; default: the
        true one).
    seed : int
        Estimate noise uses ``default_rng(seed)`` (the same stream as ``foldquad sim``);
        the sensors independent streams ``default_rng([seed, n])``: magnetometer 2, IMU 6,
        barometer 7, GPS 8, motion capture 9 (:mod:`foldquad_sitl.sensor_suite`); GARBAGE
        sensor faults 3, the bus latencies 4 and 5.
    realtime : bool
    speed_factor : float
        Lockstep pacing (``math.inf`` = max).
    slowdown : float or None
        Compute-time multiplier for the actuator delay (lockstep).
    latency_ms : float or None
        Controller → actuator latency, mean (lockstep), ms; added to the compute-time delay.
    actuator_jitter_ms : float
        ± uniform spread of that latency, ms (≤ ``latency_ms``).
    compute_jitter_ms : float
        With ``slowdown``: + U(0, this) ms of compute time per command.
    sensor_latency : LatencySpec
        Sensor → controller latency (lockstep): the estimate and actuator feedback sent at
        a tick are the plant's ``mean ± jitter`` earlier (:mod:`foldquad_sitl.hil_latency`).
    target : str or None
        Name of the target profile these came from (for the summary).
    log : callable
        Where progress and warnings go (default: stderr, captured in ``sitl.log``).
    duration_s : float or None
        Simulation time to run; None (the default: ``scenario.duration_s``) … pass
        ``math.inf`` to run until stopped.
    stop : StopSignals, optional
        Checked at every tick and wait (default: a never-requested one).
    """

    def __init__(self, link: LinkConfig, config: SitlConfig, scenario: Scenario, airframe: Airframe,
                 seed: int, *, realtime: bool = False, speed_factor: float = math.inf,
                 slowdown: float | None = None, latency_ms: float | None = None,
                 actuator_jitter_ms: float = 0.0, compute_jitter_ms: float = 0.0,
                 sensor_latency: LatencySpec = LatencySpec(), target: str | None = None,
                 log=None, duration_s: float | None = None, stop: StopSignals | None = None,
                 mixer_airframe: Airframe | None = None) -> None:
        if realtime and (slowdown is not None or latency_ms is not None or sensor_latency.active):
            raise ValueError("--slowdown/--latency-ms/--sensor-latency-ms apply to lockstep only")
        self.link = link
        self.config = config
        self.scenario = scenario
        self.seed = seed
        self.realtime = realtime
        self.speed_factor = speed_factor
        self.slowdown = slowdown
        self.latency_us = None if latency_ms is None else latency_ms * 1000.0
        self.target = target
        # own streams: the estimate noise (default_rng(seed)) stays the stream of foldquad sim
        self.actuator_delay = ActuatorDelay(LatencySpec(latency_ms or 0.0, actuator_jitter_ms),
                                            np.random.default_rng([seed, 5]),
                                            compute_time_scale=slowdown or 0.0, compute_jitter_ms=compute_jitter_ms)
        self.sensor_delay = (SensorDelayLine(sensor_latency, np.random.default_rng([seed, 4]))
                             if sensor_latency.active else None)
        self.log = log or (lambda text: print(f"foldquad-sitl: {text}", file=sys.stderr, flush=True))
        self.sim = Simulator(airframe, SimulatorConfig(
            physics_rate_hz=config.physics_rate_hz, control_rate_hz=link.hil_rate_hz,
            wind_ned_m_s=scenario.wind_ned_m_s, estimate_noise=scenario.estimate_noise,
            initial_position_ned_m=scenario.start_position_ned_m),
            np.random.default_rng(seed), scenario.initial_formation, mixer_airframe=mixer_airframe)
        self.faults = SitlFaults(self.sim, config.faults, scenario.faults, np.random.default_rng([seed, 3]),
                                 self.log)
        self.sensors = SensorSuite(config.sensors, config.home, link.hil_rate_hz, seed, faults=self.faults.sensors)
        self.battery = Battery(config.battery)
        self.battery_every = link.hil_rate_hz // config.battery.status_rate_hz
        #: Failsafe state of the ESCs: no signal (real time) and no power (battery depleted).
        self.esc_signal_lost = False
        self._last_actuator_wall_s: float | None = None
        self.failsafe_events: list[dict] = []
        self.noise_std = estimate_noise_std(scenario)
        self._odometry_covariances = hc.odometry_covariances(self.noise_std)
        duration = scenario.duration_s if duration_s is None else float(duration_s)
        #: Ticks to run; None = until stopped.
        self.n_ticks: int | None = None if math.isinf(duration) else int(round(duration * link.hil_rate_hz))
        self.stop = stop or StopSignals()
        self.steps = self.sim.config.steps_per_tick
        self.tick_us = link.tick_us
        self.gt_every = link.hil_rate_hz // config.ground_truth_rate_hz
        self.flight_log: FlightLogWriter | None = None
        self.log_dir: Path | None = None
        self._scratch_row = np.full(len(SITL_COLUMNS), np.nan)
        self._row = self._scratch_row
        self._row_state: tuple | None = None   # the newest tick's state for its log row (_after_send)
        # t_us of a tick whose battery draw _after_send still owes (a tick without BATTERY_STATUS)
        self._battery_owed_us: int | None = None
        # run_lockstep: the answered tick whose log row is committed after the next tick's send
        self._owed_log: tuple | None = None
        self.ticks_done = 0
        self.jitter_us = LogHistogram()
        #: Realtime: the newest tick a reply arrived for (replies come in tick order).
        self._last_replied_tick = -1
        self._replied_ticks = 0
        #: Why the run ended: "duration", "stopped by SIGTERM", "the controller left", …
        self.end_reason: str | None = None
        self.peer_left = False
        self.command = hc.initial_command(self.sim.arm_angles_rad)
        self._apply(self.command)
        if self.sensor_delay is not None:
            self._record_sample()
        self.actuator_delays_us = RunningStats()   # constant memory: a session may run for hours
        self._pending: list[tuple[int, ActuatorCommand]] = []
        self._last_compute_us: float | None = None
        self._reply: hc.DecodedActuators | None = None
        self._reply_tick = -1
        self._reply_compute_us: float | None = None
        self.tick = 0
        self.counters = {"replies": 0, "stale_replies": 0, "future_replies": 0, "clamped_channels": 0,
                         "rejected_channels": 0, "clamped_messages": 0, "rejected_messages": 0,
                         "compute_reports": 0, "missing_compute_reports": 0, "silence_warnings": 0,
                         "freewheel_ticks": 0, "deadline_misses": 0, "late_replies": 0,
                         "missing_replies": 0, "not_lockstep_flagged": 0, "fault_commands": 0,
                         "fault_commands_refused": 0, "esc_signal_losses": 0,
                         # real time: ticks the SITL itself started more than realtime_max_lag_ms
                         # late, where the world paused instead of catching up (run_realtime)
                         "clock_pauses": 0}
        self.paused_s = 0.0
        self.max_pause_s = 0.0
        self.lockstep_start_tick: int | None = None
        #: lockstep pacing: tick k is due (anchor wall s since the loop's start) + (k - anchor tick)
        #: x period / speed_factor; moved by a speed change while running (request_speed)
        self._pace_anchor: tuple[float, int] = (0.0, 0)
        self._speed_request: tuple[float, str] | None = None   # (factor, by whom), for the next tick
        #: speed changes while running: {"t_s": simulation time, "speed": factor or "max", "by": ...}
        self.speed_changes: list[dict] = []
        #: The collector's pauses while running (foldquad_core.gc_pauses).
        self.gc_monitor = GcPauseMonitor()
        #: the loop thread's scheduling (policy, priorities, BLAS threads), set by main()
        self.scheduling: dict | None = None
        self.profile_s = {"physics": 0.0, "sensors_encode": 0.0, "send": 0.0, "wait_and_receive": 0.0,
                          "decode": 0.0, "logging": 0.0, "pacing": 0.0}
        self.stream: MavlinkStream | None = None
        self.wall_time_s = 0.0
        self._t0: float | None = None
        self._last_checkpoint_s = -math.inf

    # -- one tick's outgoing messages ------------------------------------------------
    def _tick_wire(self, k: int) -> list:
        """Tick ``k``'s outgoing messages as :meth:`MavlinkFramer.encode_many` items: a message,
        or ``(msg id, constructor arguments)`` for the per-tick ones (no message object built)."""
        # Built from the plant's float tuples (the *_message builders of hil_codec are
        # what the typed encoders call too): no 3-element arrays on the per-tick path.
        sim = self.sim
        if self.faults.schedule:
            self.faults.due(k * self.tick_us * 1e-6)
        t_us = sim.time_us
        if self.sensor_delay is None:
            _, ep, ev, eq, ew = sim.estimate_tuple()   # the one noise draw per tick, as in foldquad sim
            motors, arms = sim.motor_thrust_n, sim.arm_angles_rad
            sample_us = t_us
        else:
            # the controller's view is the plant's sample of sensor latency ago (same noise draw count)
            sample_us, (truth, motors, arms) = self.sensor_delay.sample_at(t_us)
            _, ep, ev, eq, ew = sim.add_estimate_noise(truth)
        _, tp, tv, tq, tw = sim.truth_tuple()
        # IMU (lever arm at the GC), baro, mag, and GPS/mocap due now; the GPS/mocap readings taken
        # now for a later tick are measured after the send (_after_send)
        st = self.sensors.tick(sim, k, defer=True)
        bat = self.battery
        battery_due = k % self.battery_every == 0
        if self._battery_owed_us is not None:   # a caller that did not run _after_send
            self._update_battery(self._battery_owed_us)
            self._battery_owed_us = None
        # the draw over [t_k, t_k+1): at the plant's thrusts of this tick. Before BATTERY_STATUS when
        # this tick sends one; else _after_send draws it (while the controller computes), still before
        # the reply is applied and the physics steps, so the pack sees the same thrusts in the same order
        if battery_due:
            self._update_battery(t_us)
        else:
            self._battery_owed_us = t_us
        # (msg id, constructor arguments): the framer packs them without building the messages
        msgs: list = []
        if k % self.link.hil_rate_hz == 0:
            msgs.append(hc.encode_heartbeat())
        msgs.append((_ID_ODOMETRY, hc.odometry_args(sample_us, ep, ev, eq, ew, *self._odometry_covariances)))
        msgs.append((_ID_ACTUATOR_STATUS, hc.actuator_status_args(sample_us, motors, arms)))
        if k % self.gt_every == 0:
            msgs.append((_ID_GROUND_TRUTH, hc.ground_truth_args(t_us, tp, tv, tq, tw, self.sensors.ideal_accel_frd_m_s2,
                                                                self.config.home)))
        if battery_due:
            msgs.append(hc.encode_battery_status(bat.reading(t_us)))
        for g in st.gps:   # each valid sitl.gps.latency_ms ago
            msgs.append((_ID_HIL_GPS, hc.hil_gps_args(g.time_us, g.lat_deg, g.lon_deg, g.alt_m, g.velocity_ned_m_s,
                                                      g.eph_m, g.epv_m, g.satellites_visible, g.fix_type)))
        for m in st.mocap:   # each valid sitl.mocap.latency_ms ago
            msgs.append((_ID_VISION, hc.vision_position_args(m.time_us, m.position_ned_m, m.quaternion_wxyz,
                                                             m.position_std_m, m.attitude_std_rad)))
        msgs.append((_ID_HIL_SENSOR, hc.hil_sensor_args(t_us, st.accel_frd_m_s2, st.gyro_frd_rad_s,
                                                        st.abs_pressure_hpa, st.pressure_alt_m, st.temperature_c,
                                                        mag_frd_gauss=st.mag_frd_gauss, omit=st.omit)))
        self._row_state = (t_us, tp, tv, tq, tw, ep, eq)
        return msgs

    def _tick_messages(self, k: int) -> list:
        """Tick ``k``'s outgoing messages (ODOMETRY, ACTUATOR_OUTPUT_STATUS, …, HIL_SENSOR), built:
        :meth:`_tick_wire`'s items as message objects (the in-process callers; the same frames)."""
        return [mav.mavlink_map[m[0]](*m[1]) if type(m) is tuple else m for m in self._tick_wire(k)]

    def _update_battery(self, t_us: int) -> None:
        """The battery's draw over [t_k, t_k+1) at the plant's thrusts now; at depletion the ESCs
        cut the motors (the command in force is re-applied, disarmed) before the tick's physics."""
        sim, bat = self.sim, self.battery
        was_depleted = bat.depleted
        bat.update(sim.motor_thrust_n, sim.armed, self.tick_us * 1e-6)
        if bat.depleted and not was_depleted:
            self._failsafe("battery_depleted", t_us, f"{bat.voltage_v:.2f} V, {100 * bat.state_of_charge:.1f} %: "
                                                     "the ESCs cut the motors")
            self._apply(self.command)

    def _after_send(self) -> None:
        """The rest of the tick whose messages :meth:`_tick_messages` built last: the GPS fix and
        motion-capture pose taken for a later tick, the battery's draw over the tick when it sends
        no BATTERY_STATUS, and the log row's state part.

        Called once those messages have been sent (so in lockstep it runs while the controller
        computes, not before it gets its input) and before the reply is applied: the plant's
        motors, arms and battery are still the tick's. (A caller of ``_tick_messages`` alone gets
        the same messages: the next tick measures a deferred reading first, from the truth it was
        taken at.)"""
        t_us, tp, tv, tq, tw, ep, eq = self._row_state
        if self._battery_owed_us is not None:
            self._update_battery(self._battery_owed_us)
            self._battery_owed_us = None
        self.sensors.measure_deferred()
        sim, bat = self.sim, self.battery
        # one row assignment instead of nine slice assignments
        row = self._row = self.flight_log.begin_row() if self.flight_log is not None else self._scratch_row
        row[0:19] = (t_us, *tp, *tv, *quaternion_to_euler(*tq), *tw, *ep, *quaternion_to_euler(*eq))
        row[23:31] = (*sim.motor_thrust_n, *sim.arm_angles_rad)   # the plant's, not the delayed view
        row[32:36] = (bat.voltage_v, bat.current_a, bat.state_of_charge, 1.0 if self.motors_cut else 0.0)

    # -- ESC failsafes ---------------------------------------------------------------
    @property
    def motors_cut(self) -> bool:
        """True while the ESCs hold the motors off: no signal (real time) or no power."""
        return self.esc_signal_lost or self.battery.depleted

    def _apply(self, cmd: ActuatorCommand) -> None:
        """Hand a command to the plant through the ESCs (disarmed while they are cut)."""
        if self.motors_cut and cmd.armed:
            cmd = replace(cmd, armed=False)   # the motors spin down through their own lag
        self.sim.apply(cmd)

    def _failsafe(self, event: str, t_us: int, detail: str = "") -> None:
        """One line on stderr (``failsafe: NAME at t=… s``) and a record in the summary."""
        t_s = t_us * 1e-6
        self.failsafe_events.append({"event": event, "t_s": round(t_s, 4), "detail": detail})
        self.log(f"failsafe: {event} at t={t_s:.2f} s" + (f" ({detail})" if detail else ""))

    def _check_esc_signal(self, k: int) -> None:
        """Real time: motors off after ``esc_timeout_ms`` without an actuator message, back on the next."""
        last = self._last_actuator_wall_s
        if last is None:
            return   # never had a signal: the initial command is disarmed anyway
        silent_ms = (time.monotonic() - last) * 1000.0
        if not self.esc_signal_lost and silent_ms > self.config.esc_timeout_ms:
            self.esc_signal_lost = True
            self.counters["esc_signal_losses"] += 1
            self._failsafe("esc_signal_lost", k * self.tick_us,
                           f"no actuator message for {silent_ms:.0f} ms > esc_timeout_ms "
                           f"{self.config.esc_timeout_ms:g}: motors stopped")
            self._apply(self.command)
        elif self.esc_signal_lost and silent_ms <= self.config.esc_timeout_ms:
            self.esc_signal_lost = False
            self._failsafe("esc_signal_regained", k * self.tick_us)
            self._apply(self.command)

    def _record_sample(self) -> None:
        """The plant's sample after a physics step, for the sensor delay line."""
        sim = self.sim
        self.sensor_delay.record(sim.time_us, (sim.truth_tuple(), tuple(sim.motor_thrust_n),
                                               tuple(sim.arm_angles_rad)))

    @property
    def last_row(self) -> np.ndarray:
        """The log row of the newest tick (columns :data:`SITL_COLUMNS`), also without a log open."""
        return self._row.copy()

    def _log_command(self, k: int, cmd: ActuatorCommand, received: bool, tick_wall_s: float = math.nan) -> None:
        row = self._row
        row[19] = cmd.thrust_n if cmd.armed else 0.0
        row[20:23] = cmd.torque_nm
        row[31] = 1.0 if received else 0.0
        row[36] = tick_wall_s
        if self.flight_log is not None:
            self.flight_log.commit()
        self.ticks_done = k + 1

    # -- receiving -------------------------------------------------------------------
    def _handle(self, msgs: list, now_tick: int) -> None:
        t0 = time.perf_counter()
        for m in msgs:
            mid = type(m).id   # not m.id: HIL_SENSOR has a field called id
            if mid == mav.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT:
                # the framer decodes char fields to str, pymavlink's parser may give bytes
                name = m.name.decode(errors="replace") if isinstance(m.name, bytes) else m.name
                if name == COMPUTE_REPORT_NAME and math.isfinite(m.value) and m.value >= 0.0:
                    self._last_compute_us = float(m.value)
                    self.counters["compute_reports"] += 1
            elif mid == mav.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS:
                self._on_actuators(m, now_tick)
            elif mid == mav.MAVLINK_MSG_ID_COMMAND_LONG:
                self._on_command(m)
            elif mid == mav.MAVLINK_MSG_ID_HEARTBEAT and m.system_status == mav.MAV_STATE_POWEROFF:
                self.peer_left = True   # the controller's goodbye: it is stopping
        self.profile_s["decode"] += time.perf_counter() - t0

    def _on_command(self, m) -> None:
        """COMMAND_LONG on the HIL link: MAV_CMD_INJECT_FAILURE forwarded by the controller
        (docs/mavlink.md, "Failure injection"); applied before the next physics step."""
        if m.command != mav.MAV_CMD_INJECT_FAILURE:
            self.counters["fault_commands_refused"] += 1
            self.log(f"HIL COMMAND_LONG {m.command} ignored (only {mav.MAV_CMD_INJECT_FAILURE} is handled)")
            return
        try:
            fault = make_fault(m.param1, m.param2, m.param3)
        except FaultRefused as exc:
            self.counters["fault_commands_refused"] += 1
            self.log(f"fault command refused: {exc}")
            return
        self.counters["fault_commands"] += 1
        self.faults.inject(fault, self.sim.time_s, "controller")

    def _on_actuators(self, m, now_tick: int) -> None:
        dec = hc.decode_actuator_controls(m, self.link.scaling, self.command if self._reply is None
                                          else self._reply.command)
        self._last_actuator_wall_s = time.monotonic()
        c = self.counters
        c["replies"] += 1
        if dec.clamped:
            c["clamped_channels"] += dec.clamped
            c["clamped_messages"] += 1
        if dec.rejected:
            c["rejected_channels"] += dec.rejected
            c["rejected_messages"] += 1
        if not dec.lockstep and not self.realtime:
            c["not_lockstep_flagged"] += 1
        t_us = dec.command.time_us   # int(time_usec): m may be a WireRecord (no attributes)
        k = t_us // self.tick_us
        compute = self._last_compute_us
        self._last_compute_us = None
        if self._last_replied_tick < k <= now_tick:
            # a reply to tick k is on time if it arrived before tick k + 1 began
            self._last_replied_tick = k
            self._replied_ticks += 1
            if self.realtime and now_tick > k + 1:
                c["late_replies"] += 1
        if k > now_tick:
            c["future_replies"] += 1
            return
        if not self.realtime and k < now_tick:
            c["stale_replies"] += 1
            return
        if self.realtime and k < self._reply_tick:
            c["stale_replies"] += 1   # overtaken by a newer reply already applied
            return
        self._reply = dec
        self._reply_tick = k
        self._reply_compute_us = compute

    # -- physics with the (possibly delayed) command ----------------------------------
    def _schedule(self, t_us: int, cmd: ActuatorCommand, compute_us: float | None,
                  not_before_us: int | None = None) -> None:
        """Apply ``cmd`` (tick time ``t_us``) now or queue it for its delayed time.

        ``not_before_us``: the physics has already stepped to this time (pipelined lockstep), so
        the command must not be due earlier; :attr:`SitlServer.pipelines` guarantees it."""
        delay_us = 0.0
        if self.slowdown is not None and compute_us is None:
            self.counters["missing_compute_reports"] += 1
        if self.actuator_delay.active:
            delay_us, emulated_us = self.actuator_delay.delay_us(compute_us)
            self.actuator_delays_us.add(delay_us)
        if compute_us is not None:
            emulated = emulated_us if self.slowdown else compute_us
            if emulated > self.tick_us:
                self.counters["deadline_misses"] += 1
        if delay_us <= 0.0:
            self._pending.clear()
            self.command = cmd
            self._apply(cmd)
            return
        at = t_us + int(math.ceil(delay_us))
        if not_before_us is not None and at < not_before_us:
            raise RuntimeError(f"pipelined lockstep: the command of t = {t_us} us falls due at {at} us, "
                               f"before the physics time {not_before_us} us it already reached")
        if self._pending and at < self._pending[-1][0]:
            at = self._pending[-1][0]   # commands take effect in the order they were computed
        self._pending.append((at, cmd))

    def _advance(self) -> None:
        t0 = time.perf_counter()
        sim = self.sim
        if not self._pending and self.sensor_delay is None:
            sim.advance(self.steps)
        else:
            for _ in range(self.steps):
                while self._pending and self._pending[0][0] <= sim.time_us:
                    self.command = self._pending.pop(0)[1]
                    self._apply(self.command)
                sim.step()
                if self.sensor_delay is not None:
                    self._record_sample()
        self.profile_s["physics"] += time.perf_counter() - t0

    def _send(self, msgs: list) -> None:
        t0 = time.perf_counter()
        self.stream.send(*msgs)
        self.profile_s["send"] += time.perf_counter() - t0

    def _prepare(self, msgs: list):
        """``msgs`` framed now, sent later (:meth:`MavlinkStream.prepare`); the framing counts
        as sending in the profile, as in :meth:`_send`."""
        t0 = time.perf_counter()
        prepared = self.stream.prepare(*msgs)
        self.profile_s["send"] += time.perf_counter() - t0
        return prepared

    def _send_prepared(self, prepared) -> None:
        t0 = time.perf_counter()
        self.stream.send_prepared(prepared)
        self.profile_s["send"] += time.perf_counter() - t0

    # -- the loops -------------------------------------------------------------------
    def _leaving(self) -> bool:
        """A stop signal arrived or the controller said goodbye."""
        return self.peer_left or self.stop.requested

    def _more_ticks(self, k: int) -> bool:
        return (self.n_ticks is None or k < self.n_ticks) and not self._leaving()

    def _flush_log_if_due(self) -> None:
        """The log's completed rows once per flush interval, a summary checkpoint at most every
        SUMMARY_CHECKPOINT_S (:func:`foldquad_core.flight_log.flush_with_checkpoint`)."""
        self._last_checkpoint_s = flush_with_checkpoint(self.flight_log, self._last_checkpoint_s,
                                                        lambda: self.write_summary(final=False))

    def _wait_slice(self, remaining: float) -> float:
        """A wait inside a tick: short enough to notice a stop or a due log flush."""
        due = self.flight_log.seconds_until_due() if self.flight_log is not None else math.inf
        return max(0.0, min(remaining, MAX_WAIT_SLICE_S, due))

    @property
    def pipelines(self) -> bool:
        """Whether lockstep ticks overlap the controller's turn with the physics (once lockstep
        has started): ``sitl.lockstep_pipeline`` and an actuator delay that never lets a
        command act before the next tick (:attr:`ActuatorDelay.min_delay_us` ≥ the tick)."""
        return (self.config.lockstep_pipeline and not self.realtime
                and self.actuator_delay.min_delay_us >= self.tick_us)

    def request_speed(self, factor: float, by: str = "") -> None:
        """Lockstep: pace at ``factor`` (1 = real time, ``math.inf`` = as fast as possible) from the
        next tick on. Safe to call from a signal handler (one assignment; the loop applies it).
        ``foldquad-sitl`` calls it on SIGUSR1 (real time) and SIGUSR2 (max)."""
        self._speed_request = (float(factor), by)

    def _apply_speed_request(self, k: int, wall0: float, period: float) -> None:
        req, self._speed_request = self._speed_request, None
        factor, by = req
        if self.realtime:
            self.log(f"speed change {by} ignored: --realtime runs at the wall clock's speed")
            return
        if factor == self.speed_factor:
            return
        self.speed_factor = factor
        self._pace_anchor = (time.monotonic() - wall0, k)   # tick k is due now, the next ones at the new speed
        label = "max" if math.isinf(factor) else f"{factor:g}"
        self.speed_changes.append({"t_s": round(k * period, 4), "speed": label, "by": by})
        self.log(f"lockstep speed {label} from t = {k * period:.2f} s" + (f" ({by})" if by else ""))

    def _due_s(self, k: int, factor: float, period: float) -> float:
        """Wall time (s since the loop's start) at which tick ``k`` is due at ``factor``."""
        anchor_s, anchor_k = self._pace_anchor
        return anchor_s + (k - anchor_k) * period / factor

    def _pace(self, k: int, wall0: float, period: float) -> float:
        """Wait for tick ``k``'s wall time (the speed factor in lockstep, real time while
        freewheeling); return the tick's wall time since ``wall0``."""
        if self._speed_request is not None:
            self._apply_speed_request(k, wall0, period)
        factor = 1.0 if self.lockstep_start_tick is None else self.speed_factor
        if math.isfinite(factor):
            t0 = time.perf_counter()
            due = wall0 + self._due_s(k, factor, period)
            delay = due - time.monotonic()
            while delay > 0 and not self._leaving():
                time.sleep(min(delay, MAX_WAIT_SLICE_S))
                delay = due - time.monotonic()
            self.profile_s["pacing"] += time.perf_counter() - t0
        return time.monotonic() - wall0

    def _build_wire(self, k: int) -> list:
        t0 = time.perf_counter()
        msgs = self._tick_wire(k)
        self.profile_s["sensors_encode"] += time.perf_counter() - t0
        return msgs

    def run_lockstep(self) -> None:
        """Tick after tick: send tick k's messages, wait for the reply to tick k, step t_k → t_k+1.

        Pipelined (:attr:`pipelines`, from the first reply on) the SITL steps t_k → t_k+1 and
        builds tick k+1's messages *while* the controller computes its reply to tick k, then
        waits for that reply, schedules its command and sends tick k+1: the two processes work
        at the same time instead of one after the other. The physics and the messages are the
        same, because no command of tick k acts before t_k+1 (the actuator delay is at least a
        tick) and nothing else the reply carries reaches them, except a forwarded failure
        (MAV_CMD_INJECT_FAILURE), which then applies from tick k+1's physics on instead of tick k's.
        Tick k+1's messages are framed then too (:meth:`MavlinkStream.prepare`), so that once the
        reply has come only their write is left before the controller has its next input; a
        batch made but not sent (the loop ends) gives its sequence numbers back.
        """
        wall0 = time.monotonic()
        period = self.tick_us * 1e-6
        pipelines = self.pipelines
        k = 0
        ahead = None   # tick k's frames, made during the previous tick (pipelined)
        try:
            while self._more_ticks(k):
                self.tick = k
                tick_wall = self._pace(k, wall0, period)
                if ahead is not None:
                    prepared, ahead = ahead, None
                    self._send_prepared(prepared)
                else:
                    self._send(self._build_wire(k))
                # while the controller computes: the previous tick's log row, then this tick's rest
                self._commit_owed_log()
                self._after_send()
                stepped = pipelines and self.lockstep_start_tick is not None
                if stepped:
                    self._advance()   # t_k -> t_k+1: the commands in force, none of tick k's (see above)
                    if self._more_ticks(k + 1):
                        ahead = self._prepare(self._build_wire(k + 1))
                got = self._wait_reply(k)
                if self._leaving():
                    break   # tick k's row is not committed: the log ends with the last whole tick
                self._end_lockstep_tick(k, got, tick_wall, log_later=True, stepped=stepped)
                k += 1
        finally:
            if ahead is not None:
                self.stream.discard_prepared(ahead)   # the goodbye's sequence number follows the last sent
            self._commit_owed_log()   # the last answered tick's row (also when the link broke)

    def _end_lockstep_tick(self, k: int, got: bool, tick_wall: float, log_later: bool = False,
                           stepped: bool = False) -> None:
        """The rest of lockstep tick ``k`` once its reply came (``got``) or the freewheel wait
        ended: apply (or schedule) the reply, log the tick, advance the physics one tick
        (unless ``stepped``: the pipelined loop stepped it already, see :meth:`run_lockstep`).

        ``log_later``: the tick's command goes into its log row (and a due flush happens) at the
        next :meth:`_commit_owed_log` instead of now: ``run_lockstep`` calls it right after the
        next tick's messages have left, so that it overlaps the controller's turn. The row and
        the flushes are the same; only the moment they are written moves."""
        period = self.tick_us * 1e-6
        if got:
            if self.lockstep_start_tick is None:
                self.lockstep_start_tick = k
                self.log(f"lockstep from tick {k} (t = {k * period:.2f} s)"
                         + ("; pipelined: the physics steps while the controller computes (actuator delay "
                            ">= one tick)" if self.pipelines else ""))
            self._schedule(k * self.tick_us, self._reply.command, self._reply_compute_us,
                           not_before_us=(k + 1) * self.tick_us if stepped else None)
        else:
            self.counters["freewheel_ticks"] += 1
        if self.lockstep_start_tick is not None and math.isfinite(self.speed_factor) and math.isfinite(tick_wall):
            self.jitter_us.add((tick_wall - self._due_s(k, self.speed_factor, period)) * 1e6)
        owed = (k, self._reply.command if got else self.command, got, tick_wall)
        if log_later:
            self._owed_log = owed
        else:
            self._commit_log(owed)
        if not stepped:
            self._advance()

    def _commit_log(self, owed: tuple) -> None:
        t0 = time.perf_counter()
        self._log_command(*owed)
        self._flush_log_if_due()
        self.profile_s["logging"] += time.perf_counter() - t0

    def _commit_owed_log(self) -> None:
        """The log row of the tick :meth:`_end_lockstep_tick` left to log later, if any."""
        owed = self._owed_log
        if owed is not None:
            self._owed_log = None
            self._commit_log(owed)

    def lockstep_tick(self, answer: Callable[[list], list]) -> bool:
        """One lockstep tick in process, without the socket: :meth:`run_lockstep`'s tick with
        ``answer`` in the controller's place (tests, in-process vehicles).

        ``answer`` gets this tick's messages (ODOMETRY, ACTUATOR_OUTPUT_STATUS, HIL_SENSOR, …,
        as sent on the link) and returns the controller's replies, e.g.
        ``lambda msgs: fc.handle(msgs, time.perf_counter())``. A reply for this tick is applied
        (through the emulated delays) and the physics advances one tick; without one the last
        command holds (a freewheel tick). No pacing and no lockstep timeout: nothing here reads
        the wall clock for the flight. Returns whether this tick was answered.
        """
        k = self.tick
        msgs = self._tick_messages(k)
        self._after_send()
        self._handle(answer(msgs), k)
        got = self._reply is not None and self._reply_tick == k
        self._end_lockstep_tick(k, got, math.nan)
        self.tick = k + 1
        return got

    def _wait_reply(self, k: int) -> bool:
        """Receive until the reply to tick k (True), or False: freewheeling and the wait
        expired, or a stop / the controller's goodbye arrived."""
        t0 = time.perf_counter()
        stream = self.stream
        freewheel = self.lockstep_start_tick is None
        start = time.monotonic()
        warned = False
        try:
            while self._reply_tick != k:
                if self._leaving():
                    return False
                waited = time.monotonic() - start
                if freewheel:
                    remaining = self.config.freewheel_reply_wait_s - waited
                    if remaining <= 0.0:
                        return False
                else:
                    if waited >= self.config.lockstep_timeout_s:
                        t_us = k * self.tick_us
                        self._failsafe("lockstep_timeout", t_us, f"no reply for {waited:.1f} s of wall time")
                        raise LockstepTimeout(k, t_us * 1e-6, waited)
                    remaining = ((self.config.silence_warning_s if not warned else self.config.lockstep_timeout_s)
                                 - waited)
                    if remaining <= 0.0:
                        warned = True
                        self.counters["silence_warnings"] += 1
                        self.log(f"no actuator reply for tick {k} (t = {k * self.tick_us * 1e-6:.2f} s) "
                                 f"after {waited:.1f} s of wall time; still waiting (lockstep, giving up "
                                 f"after lockstep_timeout_s = {self.config.lockstep_timeout_s:g} s)")
                        continue
                msgs = stream.recv_messages(self._wait_slice(remaining))
                if msgs:
                    self._handle(msgs, k)
                else:
                    self._flush_log_if_due()   # a long wait: what is logged so far goes to disk
            if warned:
                self.log(f"reply for tick {k} arrived after {time.monotonic() - start:.1f} s")
            return True
        finally:
            self.profile_s["wait_and_receive"] += time.perf_counter() - t0

    def _pause_world(self, k: int, lag_s: float) -> None:
        """Real time: this loop started tick ``k`` ``lag_s`` late (it was held off itself), so the
        world pauses for that time: the ESC timer moves on with the pacing clock (the caller's)."""
        self.counters["clock_pauses"] += 1
        self.paused_s += lag_s
        self.max_pause_s = max(self.max_pause_s, lag_s)
        if self._last_actuator_wall_s is not None:
            self._last_actuator_wall_s += lag_s
        if self.counters["clock_pauses"] <= 5:
            self.log(f"tick {k} (t = {k * self.tick_us * 1e-6:.2f} s) started {lag_s * 1e3:.0f} ms late: this "
                     f"process was held off; the simulated world paused for it (realtime_max_lag_ms "
                     f"{self.config.realtime_max_lag_ms:g})")

    def run_realtime(self) -> None:
        stream = self.stream
        period = self.tick_us * 1e-6
        wall_start = time.monotonic()
        wall0 = wall_start          # the pacing clock: tick k is due at wall0 + k * period
        max_lag_s = self.config.realtime_max_lag_ms * 1e-3
        applied_tick = -1
        k = 0
        while self._more_ticks(k):
            self.tick = k
            target = wall0 + k * period
            t0 = time.perf_counter()
            while not self._leaving():
                remaining = target - time.monotonic()
                if remaining <= 0.0:
                    break
                msgs = stream.recv_messages(self._wait_slice(remaining))
                if msgs:
                    self._handle(msgs, k)
                else:
                    self._flush_log_if_due()   # else a due flush would make this wait spin
            msgs = stream.recv_messages(0.0)
            if msgs:
                self._handle(msgs, k)
            self.profile_s["wait_and_receive"] += time.perf_counter() - t0
            if self._leaving():
                break
            now = time.monotonic()
            if now - target > max_lag_s:
                # held off (frozen VM, overloaded host): pause the world rather than burst through
                # the lost ticks, which the controller, held off with us, could not have answered
                lag_s = now - target
                wall0 += lag_s
                target += lag_s
                self._pause_world(k, lag_s)
            tick_wall = now - wall_start   # logged: wall time since the start, pauses included
            got = self._reply is not None and self._reply_tick > applied_tick
            self._check_esc_signal(k)
            if got:
                applied_tick = self._reply_tick
                self._schedule(k * self.tick_us, self._reply.command, self._reply_compute_us)
                if self.lockstep_start_tick is None:
                    self.lockstep_start_tick = k
            if self.lockstep_start_tick is not None:
                self.jitter_us.add((now - target) * 1e6)
            t0 = time.perf_counter()
            out = self._tick_wire(k)
            self.profile_s["sensors_encode"] += time.perf_counter() - t0
            self._send(out)
            self._after_send()
            t0 = time.perf_counter()
            self._log_command(k, self.command, got, tick_wall)
            self._flush_log_if_due()
            self.profile_s["logging"] += time.perf_counter() - t0
            self._advance()
            k += 1

    def open_log(self, log_dir: Path) -> None:
        """Start the flight record in ``log_dir`` (the log file's schema carries the run's
        constants, so the log reads without the summary)."""
        log_dir.mkdir(parents=True, exist_ok=True)
        self.log_dir = log_dir
        self.flight_log = FlightLogWriter(
            log_dir / SITL_LOG_FILE, SITL_COLUMNS,
            metadata={"process": "foldquad-sitl", "tick_us": self.tick_us, "hil_rate_hz": self.link.hil_rate_hz,
                      "physics_rate_hz": self.config.physics_rate_hz, "seed": self.seed,
                      "mode": "realtime" if self.realtime else "lockstep", "scenario": self.scenario.name})

    def serve(self, server, log_dir: Path, start_unix_s: float | None = None) -> None:
        """Accept the controller, run until the end, send the end marker and close.

        Sends SYSTEM_TIME (``time_unix_usec`` = ``start_unix_s``, the time in the default
        log-folder name) first, so a by-hand controller writes into the same folder.
        """
        self.log(listening_sentence(self.link.bind_address, server.getsockname()[1], self.n_ticks, self.tick_us,
                                    self.realtime))
        sock = accept(server, self.link.accept_timeout_s)
        with self.stop.deferred():   # from here a stop signal ends the flight cleanly
            server.close()
            self.stream = MavlinkStream(
                # no busy-wait under a real-time policy: it would starve the other tasks of this core
                sock, src_system=1, src_component=25, name="sitl",
                spin_s=0.0 if realtime_priority_in_force() else self.link.spin_s,
                # the reply read from its unpacked payload, no message object (codec.RECORD_IDS)
                records=hc.RECORD_IDS,
                expected_msg_ids={mav.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS, mav.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT,
                                  mav.MAVLINK_MSG_ID_HEARTBEAT, mav.MAVLINK_MSG_ID_COMMAND_LONG})
            self.scheduling = scheduling_in_force()
            self.log("controller connected")
            self.open_log(log_dir)
            freeze_startup_heap()   # start-up's objects out of the collector's walks (gc_pauses.py)
            self.gc_monitor.install()
            t0 = self._t0 = time.perf_counter()
            said_goodbye = False
            try:
                start_us = int((time.time() if start_unix_s is None else start_unix_s) * 1e6)
                self.stream.send(mav.MAVLink_system_time_message(start_us, 0))
                if self.realtime:
                    self.run_realtime()
                else:
                    self.run_lockstep()
                self.wall_time_s = time.perf_counter() - t0
                if self.peer_left:
                    self.end_reason = "the controller left"
                elif self.stop.requested:
                    self.end_reason = f"stopped by {self.stop.signal_name}"
                else:
                    self.end_reason = "duration"
                said_goodbye = self.peer_left
                if not self.peer_left:
                    try:
                        self.stream.send(hc.encode_heartbeat(system_status=mav.MAV_STATE_POWEROFF))
                        said_goodbye = True
                    except LinkClosedError:
                        pass   # the controller is gone already; nothing to tell
            except LinkClosedError:
                self.end_reason = "the controller closed the link"
                raise
            finally:
                self.wall_time_s = self.wall_time_s or (time.perf_counter() - t0)
                # after a goodbye, until the controller's EOF: closing on its unread replies would
                # reset the link and could discard the goodbye before it has read it (real time)
                self.stream.close(GOODBYE_DRAIN_S if said_goodbye else 0.0)

    # -- results ---------------------------------------------------------------------
    @property
    def sim_time_s(self) -> float:
        """Simulation time of the ticks run (logged), s."""
        return self.ticks_done * self.tick_us * 1e-6

    def summary(self, final: bool = True) -> dict:
        jitter = self.jitter_us if (self.realtime or math.isfinite(self.speed_factor)) else None
        st = self.stream.stats() if self.stream is not None else None
        sim_time = self.sim_time_s
        wall = self.wall_time_s if final or self._t0 is None else time.perf_counter() - self._t0
        counters = dict(self.counters)
        if self.realtime:
            # a reply to tick j is missing if it never came (the last tick's may still be on its way)
            counters["missing_replies"] = self.ticks_done - self._replied_ticks
        return {
            "final": final,
            "end": self.end_reason,
            "mode": "realtime" if self.realtime else "lockstep",
            "seed": self.seed,
            "ticks": self.ticks_done,
            "sim_time_s": round(sim_time, 6),
            "tick_us": self.tick_us,
            "physics_rate_hz": self.config.physics_rate_hz,
            "duration_s": None if self.n_ticks is None else self.n_ticks * self.tick_us * 1e-6,
            "speed_factor": None if not math.isfinite(self.speed_factor) else self.speed_factor,
            "speed_changes": list(self.speed_changes),
            "slowdown": self.slowdown,
            "latency_ms": None if self.latency_us is None else self.latency_us / 1000.0,
            "hil_latency": self._latency_summary(),
            "lockstep_start_tick": self.lockstep_start_tick,
            # lockstep ticks stepped while the controller computed (sitl.lockstep_pipeline, run_lockstep)
            "lockstep_pipelined": self.pipelines and self.lockstep_start_tick is not None,
            "wall_time_s": round(wall, 4),
            "real_time_factor": round(sim_time / wall, 2) if wall > 0 else None,
            "counters": counters,
            # real time: wall time the world paused because this process was held off (run_realtime)
            "paused_s": round(self.paused_s, 4), "max_pause_s": round(self.max_pause_s, 4),
            "failsafe_events": list(self.failsafe_events),
            # HIL_GPS fixes and motion-capture poses sent (sitl.gps, sitl.mocap: rate, latency)
            "sensors": dict(self.sensors.counters),
            "battery": {"consumed_mah": round(self.battery.reading(0).consumed_mah, 3),
                        "remaining": round(self.battery.state_of_charge, 5),
                        "voltage_v": round(self.battery.voltage_v, 4), "depleted": self.battery.depleted},
            "faults": list(self.faults.events),
            "tick_jitter_p50_us": _rounded(jitter.percentile(50)) if jitter is not None else None,
            "tick_jitter_p99_us": _rounded(jitter.percentile(99)) if jitter is not None else None,
            "link": None if st is None else {**{k: int(getattr(st, k)) for k in (
                "messages_received", "messages_sent", "bytes_received", "bytes_sent", "bytes_skipped",
                "crc_errors", "truncated", "unexpected_type")},
                # reply waits whose receive spin lost the CPU to another process (then slept in select)
                "spin_yields_lost": self.stream.spin_yields_lost},
            "log": None if self.flight_log is None else {
                "file": SITL_LOG_FILE, "rows_written": self.flight_log.rows_written,
                "batches_written": self.flight_log.batches_written},
            "profile_s": {k: round(v, 4) for k, v in self.profile_s.items()},
            "peak_rss_mb": peak_rss_mb(),
            "gc": self.gc_monitor.summary(),
            "scheduling": self.scheduling,
        }

    def _latency_summary(self) -> dict:
        """The HIL-link delays asked for and those that happened (ms)."""
        ad, sd = self.actuator_delay, self.sensor_delay

        def stats(v: RunningStats) -> dict | None:
            if not v.count:
                return None
            return {"mean_ms": round(v.mean * 1e-3, 4), "min_ms": round(v.min * 1e-3, 4),
                    "max_ms": round(v.max * 1e-3, 4)}

        return {"target": self.target,
                "sensor_latency_ms": None if sd is None else sd.spec.mean_ms,
                "sensor_jitter_ms": None if sd is None else sd.spec.jitter_ms,
                "actuator_latency_ms": ad.latency.mean_ms, "actuator_jitter_ms": ad.latency.jitter_ms,
                "compute_time_scale": ad.compute_time_scale, "compute_jitter_ms": ad.compute_jitter_us / 1000.0,
                "sensor_age": None if sd is None else stats(sd.delays_us),
                "actuator_delay": stats(self.actuator_delays_us)}

    def write_summary(self, final: bool) -> None:
        """``sitl_summary.json`` in the log folder, atomically (a checkpoint unless ``final``)."""
        if self.log_dir is None:
            return
        write_json_atomic(self.log_dir / SITL_SUMMARY_FILE, self.summary(final=final))

    def close(self) -> None:
        """Flush and close the log, write the final summary."""
        if self.flight_log is not None:
            self.flight_log.close()
        self.write_summary(final=True)


def build_parser() -> argparse.ArgumentParser:
    shared = shared_options(config=(str(SITL_CONFIG_FILE), "link/simulator YAML (configs/sitl.yaml)"),
                            instance="TCP port 4560 + instance", seed=True)
    timing = timing_options(str(TARGETS_FILE), "flight-computer target profile in the targets file "
                                                "(configs/targets.yaml)")
    p = OneLineParser(prog="foldquad-sitl", description=__doc__.splitlines()[0], parents=[shared, timing])
    p.add_argument("--scenario", default=None,
                   help="scenario name in configs/scenarios or a YAML path; the run lasts its duration "
                        "(default: the plant of 'hover', running until stopped)")
    p.add_argument("--speed", help="lockstep pacing: 1 (real time), N, or max (default: config speed_factor)")
    add_priority_options(p)
    p.add_argument("--realtime", action="store_true", help="pace physics to the wall clock (no lockstep)")
    p.add_argument("--log-dir", "--out", dest="log_dir", default=None,
                   help="folder of the flight record (sitl_log.arrows, sitl_summary.json; "
                        "default runs/vehicle-<UTC start time>[-instance])")
    p.add_argument("--true-airframe", metavar="FILE",
                   help="the airframe the plant flies (name in configs/airframes or a YAML path); the mixer keeps "
                        "the configured one (the scenario's, as the controller's), as a real board's mixer does")
    p.add_argument("--duration-s", type=DURATION_S, help="run this long (simulation s) instead of the scenario's "
                                                         "duration or, without a scenario, until stopped")
    return p


#: Plant settings (start, wind, noise, formation) of a by-hand SITL started without --scenario.
DEFAULT_PLANT_SCENARIO = "hover"


def main(argv: list[str] | None = None) -> int:
    start_unix_s = time.time()
    args = build_parser().parse_args(argv)
    stop = StopSignals().install()
    sitl_ref: list = []   # the server, once built: SIGUSR1 / SIGUSR2 change its lockstep speed
    signal.signal(signal.SIGUSR1, lambda signum, frame: sitl_ref and sitl_ref[0].request_speed(1.0, "SIGUSR1"))
    signal.signal(signal.SIGUSR2, lambda signum, frame: sitl_ref and sitl_ref[0].request_speed(math.inf, "SIGUSR2"))
    limit_blas_threads(1)   # small matrices: a second BLAS thread only costs (process_priority.py)
    apply_priority_options(args, "foldquad-sitl")
    try:
        link, root = load_link_config(args.config)
        config = load_sitl_config(root, link)
        airframe = load_airframe()
        scenario = load_scenario(args.scenario or DEFAULT_PLANT_SCENARIO, airframe.formation_names)
        if scenario.airframe != "foldquad":
            airframe = load_airframe(scenario.airframe)
        configured = airframe          # what the board (mixer, controller) is configured with
        if args.true_airframe is not None:
            airframe = load_airframe(args.true_airframe)
            if airframe.formation_names != configured.formation_names:
                raise ValueError(f"--true-airframe {args.true_airframe}: formations "
                                 f"{', '.join(airframe.formation_names)} differ from the configured airframe's "
                                 f"({', '.join(configured.formation_names)})")
        duration_s = scenario.duration_s if args.scenario is not None else math.inf
        if args.duration_s is not None:
            if not (math.isfinite(args.duration_s) and args.duration_s > 0):
                raise ValueError(f"--duration-s must be > 0, got {args.duration_s}")
            duration_s = args.duration_s
        check_scaling_against(link, airframe.max_total_thrust_n, link.scaling.torque_max_nm)
        speed = config.speed_factor if args.speed is None else parse_speed(args.speed)
        timing = timing_from_args(args)
        if args.realtime and timing.active:
            raise ValueError("--target/--slowdown/--latency-ms/--sensor-latency-ms apply to lockstep only")
        seed = scenario.seed if args.seed is None else args.seed
        act = timing.actuator_latency
        sitl = SitlServer(link, config, scenario, airframe, seed, realtime=args.realtime,
                                speed_factor=speed, slowdown=timing.slowdown,
                                latency_ms=act.mean_ms if act.active else None, actuator_jitter_ms=act.jitter_ms,
                                compute_jitter_ms=timing.compute_jitter_ms, sensor_latency=timing.sensor_latency,
                                target=timing.target, duration_s=duration_s, stop=stop,
                                mixer_airframe=configured)
        sitl_ref.append(sitl)
        log_dir = Path(args.log_dir) if args.log_dir else vehicle_log_dir(start_unix_s, args.instance)
        warm_up_flight_log()   # pyarrow's first-use costs now, not in the first ticks
        server = listen(link.bind_address, hil_port(args.instance))
    except StopRequested as exc:
        print(f"foldquad-sitl: {exc} while starting", file=sys.stderr)
        return 0
    except (*BAD_VALUE_ERRORS, OSError) as exc:   # OSError: the HIL port is taken
        return usage_error("foldquad-sitl", exc)
    code = 0
    try:
        sitl.serve(server, log_dir, start_unix_s)
        s = sitl.summary()
        t = f"t = {sitl.sim_time_s:.2f} s"
        if sitl.peer_left:
            sitl.log(f"the controller left the HIL link at {t}; exiting")
        elif stop.requested:
            sitl.log(f"stopped by {stop.signal_name} at {t}; flight record in {log_dir}")
        else:
            sitl.log(f"done: {sitl.ticks_done} ticks in {s['wall_time_s']} s "
                           f"(x{s['real_time_factor']} real time)")
    except StopRequested as exc:
        server.close()
        sitl.log(f"{exc} before a controller connected")
    except TimeoutError as exc:
        server.close()
        print(f"foldquad-sitl: {exc}", file=sys.stderr)
        return EXIT_NO_CONTROLLER
    except LockstepTimeout as exc:
        sitl.end_reason = "lockstep timeout"
        print(f"foldquad-sitl: {exc}; exit {EXIT_LOCKSTEP_TIMEOUT}", file=sys.stderr)
        code = EXIT_LOCKSTEP_TIMEOUT
    except LinkClosedError:
        print(f"foldquad-sitl: the controller closed the HIL link at tick {sitl.ticks_done} "
              f"(t = {sitl.sim_time_s:.2f} s) without saying goodbye", file=sys.stderr)
        code = EXIT_PEER_LOST
    finally:
        stop.hold()   # a second Ctrl-C while the log closes must not cut it short
        sitl.close()
    return code


if __name__ == "__main__":
    sys.exit(main())
