"""The parts of both ticks that ``foldquad bench tick`` measures, each with its budget.

A part is a name, the process it runs in (``"sitl"`` or ``"fc"``), the callables whose
time is its time, and a budget in µs per 10 ms tick. ``foldquad bench tick`` flies the
default mission with both processes started under :mod:`foldquad.bench.tick_probe`, which
wraps every target of its process before the process builds anything: each call is timed,
*exclusive* of the calls to other targets it makes (so a part nested in another — the
attitude MPC inside ``FlightController.step`` — is counted once, in its own part). A
part's figure is, per target, the median time of one call × that target's calls per tick
(so the position MPC, called on every 10th tick, counts a tenth of its median solve),
summed over the targets.

Targets are ``"module:function"`` or ``"module:Class.method"``; a target must be looked
up through its module or class at call time (``hc.decode_odometry(m)``, ``self.step(…)``),
which is how the processes call them: a name imported with ``from module import f`` into
the caller would not be seen. A part none of whose targets was called in the flight stops
the bench with an error naming it (a renamed or moved method), so the list cannot go
stale silently. A part that only some configurations call says which in ``requires``
(:data:`FEATURES`: the onboard EKF, the ``default`` controller's disturbance observers, its
delay compensation); the bench flies the fullest configuration by default, so every part is
measured, and a configuration without a feature leaves that part out of the table instead
of failing it (``--controller paper`` has no observers). A part whose features *were* flown
and none of whose targets was called is still an error.

To add a part (an estimator, a disturbance observer, …), append one entry to ``PARTS``::

    TickPart("fc.ekf", "fc", ("firmware_model.estimation.ekf:Ekf.predict",
                              "firmware_model.estimation.ekf:Ekf.update_gps"), budget_us=150.0,
             what="EKF prediction and fusion"),

and give it a budget about twice its median on the reference machine (the bench prints
the medians). Each target may appear in one part of its process only.
"""

from __future__ import annotations

from dataclasses import dataclass

PROCESSES = ("sitl", "fc")


#: What a part may require of the flown configuration: ``ekf`` (``--estimator ekf``), ``observers``
#: (the ``default`` controller's MPC_DOB_EN / MPC_TOB_EN), ``delay_compensation`` (its MPC_DELAY_EN
#: with a loop delay of at least one tick: with none the prediction is the identity and not called),
#: ``morph_preview`` (MPC_MORPH_EN), ``rate_filter`` (MPC_RATE_KF_Q > 0).
FEATURES = ("ekf", "observers", "delay_compensation", "morph_preview", "rate_filter")


@dataclass(frozen=True)
class TickPart:
    """One measured part of a tick.

    Parameters
    ----------
    name : str
        Key in the bench's ``parts`` / ``budget_us`` (``<process>.<part>``).
    process : str
        ``"sitl"`` or ``"fc"``: the process whose probe times its targets.
    targets : tuple of str
        ``"module:function"`` or ``"module:Class.method"``.
    budget_us : float
        Longest acceptable median cost per tick, µs; the bench exits 1 above it.
    what : str
        One line for the report.
    requires : tuple of str
        Of :data:`FEATURES`: the configuration features without which no target is called.
    """

    name: str
    process: str
    targets: tuple[str, ...]
    budget_us: float
    what: str = ""
    requires: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.process not in PROCESSES:
            raise ValueError(f"tick part {self.name!r}: process must be one of {PROCESSES}, got {self.process!r}")
        if not self.targets or not all(":" in t for t in self.targets):
            raise ValueError(f"tick part {self.name!r}: targets must be 'module:qualname' strings, "
                             f"got {self.targets!r}")
        if not self.budget_us > 0.0:
            raise ValueError(f"tick part {self.name!r}: budget_us must be > 0, got {self.budget_us!r}")
        unknown = [f for f in self.requires if f not in FEATURES]
        if unknown:
            raise ValueError(f"tick part {self.name!r}: requires {unknown} not of {FEATURES}")


_SITL = "foldquad_sitl.sitl_process:SitlServer"
_FC = "firmware_model.fc_process:FcProcess"
_CODEC = "foldquad_core.hil.codec"
_FRAMER = "foldquad_core.hil.stream:MavlinkFramer"
_LOG = "foldquad_core.flight_log:FlightLogWriter"
_HIST = "foldquad_core.streaming_stats:LogHistogram.add"
_DOB = "firmware_model.control.disturbance_observer"
_DP = "firmware_model.control.delay_predictor"

#: The calls whose count is a process's number of ticks.
TICK_MARKERS = {"sitl": f"{_SITL}._tick_wire", "fc": f"{_FC}._tick"}

#: Timed too, but not a part: the SITL's wait for the controller's reply in the probed flight
#: (exclusive of the reply's decoding). Minus the controller's parts, it is what the hand-over
#: between the two processes costs per tick in that flight (wake-ups, scheduling, loops).
WAIT_TARGET = f"{_SITL}._wait_reply"

#: Timed too, not a part: the controller's socket send of its reply. It happens inside
#: ``FcProcess.handle`` (the reply leaves before the tick's bookkeeping), so untimed it would count
#: in that target's exclusive time (fc.hil_decode); the socket's cost is the round trip's.
REPLY_SEND_TARGET = "foldquad_core.hil.stream:MavlinkStream.send"

#: The socket round trip is measured apart (a ping-pong of one tick's bytes between two
#: processes over loopback TCP, without encoding or decoding): its name and budget.
ROUND_TRIP = "link.socket_round_trip"
ROUND_TRIP_BUDGET_US = 100.0

#: Budget of the sum of all parts, µs per tick (the compute limit is 10 ms / the sum).
SUM_BUDGET_US = 1400.0

# Budgets: about twice the medians measured on the 2-core VM on 2026-12-19 (docs/benchmarks.md);
# the sum's: 720 us measured, so the compute limit may not fall below x7.
PARTS: tuple[TickPart, ...] = (
    # -- foldquad-sitl ------------------------------------------------------------------
    TickPart("sitl.physics", "sitl", (f"{_SITL}._advance", f"{_SITL}._schedule"), budget_us=300.0,
             what="the command applied, then 10 physics steps of 1 ms (mixer, motors, servos, RK4)"),
    TickPart("sitl.sensors", "sitl", (f"{_SITL}._tick_wire", f"{_SITL}._after_send"), budget_us=120.0,
             what="sensor synthesis: estimate noise, IMU (lever arm)/baro/magnetometer, GPS and motion capture "
                  "with their latency queues (SensorSuite.tick), battery, the log row's state"),
    TickPart("sitl.hil_encode", "sitl",
             (f"{_CODEC}:odometry_args", f"{_CODEC}:actuator_status_args",
              f"{_CODEC}:ground_truth_args", f"{_CODEC}:encode_battery_status",
              f"{_CODEC}:hil_sensor_args", f"{_CODEC}:hil_gps_args", f"{_CODEC}:vision_position_args",
              f"{_CODEC}:encode_heartbeat", f"{_FRAMER}.encode_many"),
             budget_us=100.0, what="the tick's messages built and framed"),
    TickPart("sitl.hil_decode", "sitl", (f"{_FRAMER}.feed", f"{_SITL}._handle"), budget_us=100.0,
             what="the reply parsed, validated and matched to its tick"),
    TickPart("sitl.log_row_and_statistics", "sitl",
             (f"{_SITL}._log_command", f"{_SITL}._flush_log_if_due", f"{_LOG}.flush", _HIST), budget_us=20.0,
             what="the log row committed, flushed once a second; jitter statistics"),
    # -- foldquad-fc --------------------------------------------------------------------
    TickPart("fc.hil_decode", "fc",
             (f"{_FRAMER}.feed", f"{_CODEC}:decode_odometry", f"{_CODEC}:decode_actuator_status",
              f"{_CODEC}:decode_hil_sensor", f"{_CODEC}:decode_battery_status", f"{_FC}.handle",
              "firmware_model.sensor_inbox:SensorInbox.offer", "firmware_model.sensor_inbox:SensorInbox.take"),
             budget_us=200.0, what="the batch parsed and decoded (GPS and motion capture into the SensorInbox), dispatched to the tick"),
    TickPart("fc.sensor_health", "fc", ("firmware_model.sensor_health:SensorHealthMonitor.update",),
             budget_us=50.0, what="raw-sensor checks on HIL_SENSOR"),
    TickPart("fc.commander_and_failsafes", "fc",
             ("firmware_model.mission.commander:Commander.observe",
              "firmware_model.mission.commander:Commander.before_tick",
              "firmware_model.mission.commander:Commander.after_tick"),
             budget_us=120.0, what="modes, watchdogs, failsafes, mission and formation tasks"),
    TickPart("fc.failure_detector", "fc",
             ("firmware_model.control.failure_detector:MotorFailureDetector.update",
              "firmware_model.control.flight_controller:FlightController._check_arms"),
             budget_us=60.0, what="motor and servo failure detection"),
    TickPart("fc.position_mpc", "fc", ("firmware_model.control.position_mpc:PositionMpc.step",),
             budget_us=50.0, what="position MPC (10 Hz: a tenth of a solve per tick)"),
    TickPart("fc.attitude_mpc", "fc", ("firmware_model.control.attitude_mpc:AttitudeMpc.step",),
             budget_us=120.0, what="attitude MPC"),
    TickPart("fc.controller_other", "fc", ("firmware_model.control.flight_controller:FlightController.step",
                                           "firmware_model.control.flight_controller:FlightController.prepare_next_tick",
                                           "firmware_model.control.mpc_cascade:MpcCascade.prepare_next_tick"),
             # 60 us was 2.5x the 23.8 us of 2026-12-19; the part then took the default preset's
             # cascade work around its observers (48 us at 11:25 on 2026-12-24) and its setpoint ramp
             # (64-92 us in the evening); after 7712580-8d64981 (-25 %) 48-66 us in 7 runs at load
             # 1.1-2.5 (the rate filter included, now fc.rate_filter): about twice that, as for every part
             budget_us=100.0, what="the cascade around the MPCs: references, prefilter, setpoint and formation ramps"),
    # the fullest configuration's additions (issues H and I): budgets twice the medians of 2026-12-24
    # (130 / 51 / 38 us at load average 7 on 2 CPUs, docs/benchmarks.md)
    TickPart("fc.estimator", "fc", ("firmware_model.estimation.onboard:OnboardEstimator.step",), budget_us=260.0,
             what="the onboard EKF: the tick's aiding samples, IMU prediction, delayed fusion, output predictor",
             requires=("ekf",)),
    TickPart("fc.disturbance_observers", "fc",
             (f"{_DOB}:AccelerationDisturbanceObserver.update", f"{_DOB}:AccelerationDisturbanceObserver.command",
              f"{_DOB}:TorqueDisturbanceObserver.update", f"{_DOB}:AccelerationDisturbanceObserver.prepare"),
             budget_us=100.0,
             what="the default controller's external-acceleration and torque observers (MPC_DOB_EN, MPC_TOB_EN)",
             requires=("observers",)),
    TickPart("fc.delay_predictor", "fc",
             (f"{_DP}:predict_attitude", f"{_DP}:predict_position", f"{_DP}:disturbance_term",
              f"{_DP}:CommandHistory.push", f"{_DP}:CommandHistory.rows", f"{_DP}:CommandHistory.prepare"),
             budget_us=80.0,
             what="delay compensation (MPC_DELAY_EN): both MPCs' states predicted over the loop delay",
             requires=("delay_compensation",)),
    TickPart("fc.morph_preview", "fc",
             ("firmware_model.control.morph_preview:MorphPreview.update",
              "firmware_model.control.morph_preview:MorphPreview.offsets",
              "firmware_model.control.morph_preview:MorphPreview.arms_at"), budget_us=5.0,
             what="the default controller's morphing preview (MPC_MORPH_EN): a change's arms and lag torque "
                  "over the attitude horizon (averaged over the flight: it works during changes; 1.4 us median "
                  "per tick at load 1.4 on 2026-12-24, budget about 3x for the machine's drift)",
             requires=("morph_preview",)),
    TickPart("fc.rate_filter", "fc",
             ("firmware_model.control.rate_filter:RateFilter.update",
              "firmware_model.control.mpc_cascade:MpcCascade._inertia_at"), budget_us=12.0,
             what="the default controller's rate filter (MPC_RATE_KF_Q): the Euler rates through the MPC's model, "
                  "with the inertia at the measured arms (4.0 us median at load 1.8 on 2026-12-24 21:26; budget "
                  "about 2x that at the machine's slower speed)",
             requires=("rate_filter",)),
    TickPart("fc.log_row_and_statistics", "fc",
             (f"{_LOG}.append", f"{_LOG}.flush", f"{_FC}._flush_log_if_due", _HIST), budget_us=20.0,
             what="the log row, flushed once a second; compute-time histogram"),
    TickPart("fc.tick_bookkeeping", "fc", (f"{_FC}._tick", f"{_FC}._finish_tick"), budget_us=70.0,
             what="the process's tick around the controller: inputs, counters, the reply's command"),
    TickPart("fc.hil_encode", "fc", (f"{_CODEC}:encode_actuator_controls", f"{_FRAMER}.encode_many"),
             budget_us=40.0, what="HIL_ACTUATOR_CONTROLS built and framed"),
    TickPart("fc.gcs_link_poll", "fc", ("firmware_model.mavlink.gcs_link:GcsLink.poll",), budget_us=60.0,
             what="the ground-station link's poll: receive, telemetry streams, deferred work"),
)


def parts_of(process: str, parts: tuple[TickPart, ...] = PARTS) -> tuple[TickPart, ...]:
    """The parts timed in ``process``; raises ValueError when a target is listed twice there."""
    mine = tuple(p for p in parts if p.process == process)
    seen: dict[str, str] = {}
    for p in mine:
        for t in p.targets:
            if t in seen:
                raise ValueError(f"tick parts {seen[t]!r} and {p.name!r} both time {t} in {process}")
            seen[t] = p.name
    return mine


__all__ = ["FEATURES", "PARTS", "PROCESSES", "REPLY_SEND_TARGET", "ROUND_TRIP", "WAIT_TARGET", "ROUND_TRIP_BUDGET_US",
           "SUM_BUDGET_US", "TICK_MARKERS", "TickPart", "parts_of"]
