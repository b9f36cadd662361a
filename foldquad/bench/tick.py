"""``foldquad bench tick``: what each part of both ticks costs, their sum as a compute limit, and
how close the two flights come to it.

One invocation:

The configuration is the fullest the controller flies (``--controller default --estimator ekf``,
motion-capture aiding, a one-tick actuator-bus latency of :data:`BUS_LATENCY_MS` that the
``default`` controller's delay compensation predicts over), so that the onboard EKF, the
disturbance observers and the delay predictor are all called and each has its part; the
options choose another (``--controller paper --estimator truth`` is the paper's setup: those
parts are then left out, :data:`~foldquad.bench.tick_parts.FEATURES`). All three flights fly
the same configuration.

1. **Parts.** Flies the default mission (``hover_mission``: take-off, hover, X→H→Y→T, land,
   flown from the ground station) as ``foldquad run`` does — two processes in lockstep over
   loopback TCP, the orchestrator as ground station — but with both processes started under
   :mod:`foldquad.bench.tick_probe`, which times every call of each part's targets
   (:data:`foldquad.bench.tick_parts.PARTS`) exclusive of the nested ones. A part's figure is
   its median cost per 10 ms tick (per target: median call × calls per tick).
2. **Socket round trip.** One tick's bytes (the SITL's batch, the controller's reply) bounced
   between two processes over loopback TCP with the link's receive spin, no encoding or
   decoding: the median round trip.
3. **Compute limit.** The sum of all parts; ``tick / sum`` as a real-time factor is what the
   two-process loop could reach if nothing but the parts cost time.
4. **Flights.** The 60 s hover (``hover`` scenario) in process (``foldquad sim``'s loop) and
   in lockstep (``foldquad run --scenario hover``, unprobed): both real-time factors and each
   vehicle process's peak RSS (VmHWM).
5. **Start-up.** How long ``foldquad-fc`` (ground-station mode) takes from its start to its HIL
   connection, everything built (printed; target ≤ 1 s).

Every part and the sum have a budget (:mod:`foldquad.bench.tick_parts`); the command exits 1
when one is exceeded. ``--short`` (the test) flies a few seconds of each, to show the bench
runs; its figures are not the benchmark's. ``--json`` prints ``compute_limit_rtf``,
``inprocess_rtf``, ``lockstep_rtf``, ``peak_rss_mb`` (``sitl``, ``fc``), ``parts`` (name →
median µs per tick) and ``budget_us`` (name → budget).
"""

from __future__ import annotations

import dataclasses
import json
import os
import select
import socket
import statistics
import sys
import tempfile
import time
from pathlib import Path

from foldquad.bench.startup import FC_READY_TARGET_S, StartupBenchError, fc_start
from foldquad.bench.tick_parts import (FEATURES, PARTS, ROUND_TRIP, ROUND_TRIP_BUDGET_US, SUM_BUDGET_US, WAIT_TARGET,
                                       TickPart)

#: The flights' length, s (full and ``--short``).
FLIGHT_S = 60.0
SHORT_FLIGHT_S = 3.0
#: Simulation time of the probed mission in ``--short`` (the full bench flies the whole mission).
SHORT_MISSION_S = 8.0
ROUND_TRIPS = 3000
#: The SITL's parts a pipelined lockstep tick runs while the controller computes (the physics
#: step and the next tick's sensors: docs/mavlink.md, "Pipelined lockstep").
PIPELINED_PARTS = ("sitl.physics", "sitl.sensors")
SHORT_ROUND_TRIPS = 200
PARTS_SCENARIO = "hover_mission"
FLIGHT_SCENARIO = "hover"
JSON_KEYS = ("compute_limit_rtf", "inprocess_rtf", "lockstep_rtf", "peak_rss_mb", "parts", "budget_us")
#: The configuration flown by default: the fullest (every part called).
CONTROLLER = "default"
ESTIMATOR = "ekf"
AIDING = "mocap"
#: Actuator-bus latency of the flights, ms: one 10 ms tick, so that the delay compensation
#: (MPC_DELAY_EN, told the latency as ``foldquad run`` tells it) predicts over one tick; with no
#: delay its prediction is the identity and is not called.
BUS_LATENCY_MS = 10.0


@dataclasses.dataclass(frozen=True)
class TickConfig:
    """What the bench's flights fly: controller, estimator (with ``aiding``), actuator-bus latency."""

    controller: str = CONTROLLER
    estimator: str = ESTIMATOR
    aiding: str = AIDING
    bus_latency_ms: float = BUS_LATENCY_MS

    def __post_init__(self) -> None:
        from foldquad_core.scenario import ESTIMATORS
        if self.estimator not in ESTIMATORS:
            raise ValueError(f"--estimator: {self.estimator!r} is not one of {', '.join(ESTIMATORS)}")
        if not (isinstance(self.bus_latency_ms, (int, float)) and 0.0 <= self.bus_latency_ms <= 200.0):
            raise ValueError(f"bus_latency_ms: {self.bus_latency_ms!r} must be in [0, 200]")

    def tuning(self):
        """The controller tuning as ``foldquad-fc`` builds it for this configuration (the bus
        latency added to MPC_DELAY_MS)."""
        from firmware_model.control.flight_controller import ControllerTuning
        from firmware_model.control.flight_controller import with_bus_delay
        return with_bus_delay(ControllerTuning.load(controller=self.controller), self.bus_latency_ms)

    def features(self) -> frozenset[str]:
        """The :data:`~foldquad.bench.tick_parts.FEATURES` this configuration calls."""
        from firmware_model.control.delay_predictor import delay_ticks
        from firmware_model.control.mpc_cascade import CascadeParts
        from foldquad_core.hil.link_config import load_link_config
        tuning = self.tuning()           # an unknown controller: UnknownControllerError (a ValueError)
        # only the registry's ``default`` flies the preset's parts (controllers._make_default);
        # ``paper`` is the cascade with none, ``pid`` another law
        parts = tuning.controller.parts if self.controller == "default" else CascadeParts()
        have = set()
        if self.estimator == "ekf":
            have.add("ekf")
        if parts.position_observer or parts.torque_observer:
            have.add("observers")
        if parts.morph_preview:
            have.add("morph_preview")
        if parts.rate_filter_noise_rad_s2 > 0.0:
            have.add("rate_filter")
        if parts.delay_compensation and delay_ticks(parts.delay_ms, load_link_config()[0].hil_rate_hz) > 0:
            have.add("delay_compensation")
        return frozenset(have)

    def label(self) -> str:
        return (f"--controller {self.controller} --estimator {self.estimator}"
                f"{' --aiding ' + self.aiding if self.estimator == 'ekf' else ''}, "
                f"{self.bus_latency_ms:g} ms actuator-bus latency")


class TickBenchError(RuntimeError):
    """A flight of the bench failed or a part could not be measured (the message says which)."""


# -- 1. the parts ----------------------------------------------------------------------
def probe_command(probe_dir: Path):
    """``run_mavlink(child_command=…)``: each child under the probe, its figures in ``probe_dir``."""
    def command(name: str, args: list[str]) -> list[str]:
        return [sys.executable, "-m", "foldquad.bench.tick_probe", name, str(probe_dir / f"{name}_probe.json"),
                "--", *args]
    return command


def flown_parts(features=frozenset(FEATURES), parts: tuple[TickPart, ...] = PARTS) -> tuple[TickPart, ...]:
    """The parts a configuration with ``features`` calls (those whose ``requires`` it has)."""
    return tuple(p for p in parts if set(p.requires) <= set(features))


def part_costs_us(probes: dict[str, dict], parts: tuple[TickPart, ...] = PARTS) -> dict[str, float]:
    """Median cost per tick of each part, µs, from both processes' probe figures.

    ``parts``: those the flown configuration calls (:func:`flown_parts`).

    Raises
    ------
    TickBenchError
        A part none of whose targets was called (the target was renamed, moved, or is
        imported by name into its caller).
    """
    out = {}
    for part in parts:
        probe = probes[part.process]
        ticks = max(1, int(probe["ticks"]))
        total, called = 0.0, False
        for target in part.targets:
            t = probe["targets"].get(target)
            if t is None or not t["calls"]:
                continue
            called = True
            total += t["median_ns"] * 1e-3 * t["calls"] / ticks
        if not called:
            raise TickBenchError(f"tick part {part.name}: none of its targets was called in the {part.process} "
                                 f"process ({', '.join(part.targets)}): renamed, moved or imported by name?")
        out[part.name] = total
    return out


def probed_flight(out_dir: Path, *, short: bool, config: TickConfig = TickConfig()) -> tuple[dict[str, dict], dict]:
    """Fly the mission with both processes probed; return each process's probe figures and
    the run's summary."""
    from foldquad.run.orchestrator import run_mavlink

    out_dir.mkdir(parents=True, exist_ok=True)
    for name in ("sitl", "fc"):
        (out_dir / f"{name}_probe.json").unlink(missing_ok=True)
    res = run_mavlink(PARTS_SCENARIO, out_dir / "run", speed="max", signing=False,
                      duration_s=SHORT_MISSION_S if short else None, child_command=probe_command(out_dir),
                      controller=config.controller, estimator=config.estimator, aiding=config.aiding,
                      latency_ms=config.bus_latency_ms or None)
    probes = {}
    for name in ("sitl", "fc"):
        path = out_dir / f"{name}_probe.json"
        if not path.exists():
            raise TickBenchError(f"the probed {name} wrote no figures: {res.message}\n{res.details}")
        probes[name] = json.loads(path.read_text())
        if "error" in probes[name]:
            raise TickBenchError(f"the probed {name}: {probes[name]['error']}")
        if probes[name]["exit"] != 0:
            raise TickBenchError(f"the probed {name} exited {probes[name]['exit']}: {res.message}\n{res.details}")
    # a cut-short mission (--short) ends before the landing: the ground station's verdict is
    # not the bench's; both processes ending normally is
    if res.failed in ("sitl", "fc"):
        raise TickBenchError(f"probed flight: {res.message}\n{res.details}")
    return probes, res.summary or {}


# -- 2. the socket round trip ------------------------------------------------------------
def _recv_exact(sock: socket.socket, n: int, spin_s: float) -> None:
    """Read ``n`` bytes as :class:`MavlinkStream` waits: spin ``spin_s`` (yielding), then select."""
    got = 0
    spin_end = time.monotonic() + spin_s
    while got < n:
        try:
            chunk = sock.recv(65536)
            if not chunk:
                raise ConnectionError("peer closed")
            got += len(chunk)
            continue
        except BlockingIOError:
            pass
        if time.monotonic() < spin_end:
            os.sched_yield()
        else:
            select.select([sock], [], [], 5.0)


def tick_bytes() -> tuple[bytes, bytes]:
    """One lockstep tick on the wire: the SITL's batch and the controller's reply (framed)."""
    from foldquad.bench.hotpaths import _hil_tick_messages
    from foldquad_core.hil.stream import MavlinkFramer

    msgs = _hil_tick_messages()   # odometry, actuator status, ground truth, HIL_SENSOR, heartbeat, reply
    framer = MavlinkFramer()
    return framer.encode_many(msgs[:4]), framer.encode_many(msgs[5:])


def socket_round_trip_us(rounds: int, spin_s: float) -> float:
    """Median round trip of one tick's bytes between this process and a forked one, µs."""
    from foldquad_core.hil.stream import set_tcp_nodelay

    batch, reply = tick_bytes()
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    port = server.getsockname()[1]
    pid = os.fork()
    if pid == 0:   # the controller's end: answer every batch with a reply
        code = 0
        try:
            server.close()
            c = socket.create_connection(("127.0.0.1", port), timeout=5.0)
            set_tcp_nodelay(c)
            c.setblocking(False)
            for _ in range(rounds):
                _recv_exact(c, len(batch), spin_s)
                c.send(reply)
            c.close()
        except BaseException:  # noqa: BLE001 (a forked child must never return into the caller)
            code = 1
        os._exit(code)
    samples = []
    try:
        server.settimeout(10.0)
        conn, _ = server.accept()
        set_tcp_nodelay(conn)
        conn.setblocking(False)
        clock = time.perf_counter_ns
        for _ in range(rounds):
            t0 = clock()
            conn.send(batch)
            _recv_exact(conn, len(reply), spin_s)
            samples.append(clock() - t0)
        conn.close()
    finally:
        server.close()
        _, status = os.waitpid(pid, 0)
    if status != 0:
        raise TickBenchError(f"socket round trip: the echo process failed (wait status {status})")
    return statistics.median(samples) * 1e-3


# -- 4. the flights ------------------------------------------------------------------------
def inprocess_rtf(duration_s: float, config: TickConfig = TickConfig()) -> float:
    """Real-time factor of the hover in process (``foldquad sim``'s loop, no log files)."""
    from foldquad.sim.closed_loop import run_closed_loop
    from foldquad_core.airframe import load_airframe
    from foldquad_core.scenario import load_scenario

    af = load_airframe()
    sc = dataclasses.replace(load_scenario(FLIGHT_SCENARIO, af.formation_names), duration_s=duration_s)
    tuning = config.tuning()
    t0 = time.perf_counter()
    # its event lines (``EKF ready: armed at …``) are not the bench's: they would land in its table
    run_closed_loop(sc, af, tuning, apply_faults=True, controller_latency_ms=config.bus_latency_ms or None,
                    estimator=config.estimator, aiding=config.aiding, log=lambda text: None)
    return duration_s / (time.perf_counter() - t0)


def lockstep_flight(duration_s: float, out_dir: Path, config: TickConfig = TickConfig()) -> dict:
    """The hover in lockstep, unprobed: its summary (real-time factor, peak RSS)."""
    from foldquad.run.orchestrator import run_mavlink

    res = run_mavlink(FLIGHT_SCENARIO, out_dir, duration_s=duration_s, speed="max", controller=config.controller,
                      estimator=config.estimator, aiding=config.aiding, latency_ms=config.bus_latency_ms or None)
    if not res.ok:
        raise TickBenchError(f"lockstep flight failed: {res.message}\n{res.details}")
    return res.summary


# -- 5. the controller's start ---------------------------------------------------------------
def fc_ready_s(timeout_s: float = 30.0) -> float:
    """Wall time from starting ``foldquad-fc`` (ground-station mode, as ``make run``) to its HIL
    connection — everything built (controller, commander, ground-station links, log) — s
    (one start of ``foldquad bench startup``: :func:`foldquad.bench.startup.fc_start`)."""
    try:
        return fc_start(timeout_s).wall_s
    except StartupBenchError as exc:
        raise TickBenchError(str(exc)) from None


# -- the bench -----------------------------------------------------------------------------
def run_tick_bench(*, short: bool = False, out_dir: str | Path | None = None,
                   config: TickConfig = TickConfig()) -> dict:
    """Measure the parts, the round trip and both flights; return the figures.

    Returns
    -------
    dict
        The ``--json`` keys (:data:`JSON_KEYS`) plus ``over_budget`` (names over their budget,
        ``"sum"`` for the sum), ``sum_us``, ``sum_budget_us``, ``what`` (part → one line),
        ``ticks`` (probed ticks per process), ``short``, ``configuration`` and ``not_flown``
        (the parts this configuration does not call).
    """
    from foldquad_core.hil.link_config import load_link_config

    link, _ = load_link_config()
    features = config.features()
    flown = flown_parts(features)
    tmp = tempfile.TemporaryDirectory(prefix="foldquad-bench-tick-") if out_dir is None else None
    root = Path(tmp.name if tmp is not None else out_dir)
    try:
        rt_us = socket_round_trip_us(SHORT_ROUND_TRIPS if short else ROUND_TRIPS, link.spin_s)
        probes, mission = probed_flight(root / "parts", short=short, config=config)
        parts = part_costs_us(probes, flown)
        w = probes["sitl"]["targets"][WAIT_TARGET]
        wait_us = w["median_ns"] * 1e-3 * w["calls"] / max(1, probes["sitl"]["ticks"]) if w["calls"] else 0.0
        pipelined = bool((mission.get("link") or {}).get("lockstep_pipelined"))
        parts[ROUND_TRIP] = rt_us
        flight_s = SHORT_FLIGHT_S if short else FLIGHT_S
        rtf_in = inprocess_rtf(flight_s, config)
        lock = lockstep_flight(flight_s, root / "lockstep", config)
        ready_s = fc_ready_s()
    finally:
        if tmp is not None:
            tmp.cleanup()
    budgets = {p.name: p.budget_us for p in flown}
    budgets[ROUND_TRIP] = ROUND_TRIP_BUDGET_US
    total = sum(parts.values())
    over = [n for n, v in parts.items() if v > budgets[n]]
    if total > SUM_BUDGET_US:
        over.append("sum")
    rss = lock["processes"]
    return {
        "compute_limit_rtf": round(link.tick_us / total, 2),
        "inprocess_rtf": round(rtf_in, 2),
        "lockstep_rtf": lock["real_time_factor"],
        "peak_rss_mb": {"sitl": rss["sitl"]["peak_rss_mb"], "fc": rss["fc"]["peak_rss_mb"]},
        "parts": {n: round(v, 2) for n, v in parts.items()},
        "budget_us": budgets,
        "over_budget": over,
        "sum_us": round(total, 2),
        "sum_budget_us": SUM_BUDGET_US,
        "what": {p.name: p.what for p in flown} | {ROUND_TRIP: "one tick's bytes there and back, loopback TCP"},
        "ticks": {n: probes[n]["ticks"] for n in probes},
        "short": short,
        "configuration": config.label(),
        "not_flown": [p.name for p in PARTS if p not in flown],
        "fc_ready_s": round(ready_s, 3),
        # the probed mission's processes (the controller with its ground-station link; the
        # probe's wrappers and samples add a little)
        "mission_peak_rss_mb": {n: mission.get("processes", {}).get(n, {}).get("peak_rss_mb") for n in ("sitl", "fc")},
        # the SITL's wait for the reply in the probed flight, and what of it the controller's
        # parts do not explain: the hand-over between the processes
        "sitl_wait_us": round(wait_us, 2),
        # pipelined (a 10 ms bus latency: docs/mavlink.md, "Pipelined lockstep") the SITL steps
        # and builds the next tick while the controller computes, so that work is not waited for
        "pipelined": pipelined,
        "handover_us": round(wait_us - (sum(v for n, v in parts.items() if n.startswith("fc."))
                                        - (sum(parts[n] for n in PIPELINED_PARTS if n in parts) if pipelined else 0.0)),
                             2),
    }


def format_report(r: dict) -> str:
    """The table ``foldquad bench tick`` prints."""
    load = os.getloadavg()
    lines = [f"foldquad bench tick{' --short (figures not representative)' if r['short'] else ''}: "
             f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} CPUs",
             f"configuration of all three flights: {r['configuration']}",
             f"parts: median cost per 10 ms tick ({r['ticks']['sitl']} SITL / {r['ticks']['fc']} controller "
             f"ticks of the probed {PARTS_SCENARIO} flight)",
             f"  {'part':32s} {'median':>9s} {'budget':>8s}"]
    for name, us in r["parts"].items():
        flag = "  OVER" if name in r["over_budget"] else ""
        lines.append(f"  {name:32s} {us:6.1f} us {r['budget_us'][name]:5.0f} us{flag}  {r['what'][name]}")
    if r["not_flown"]:
        lines.append(f"  (not called in this configuration: {', '.join(r['not_flown'])})")
    lines.append(f"  {'sum':32s} {r['sum_us']:6.1f} us {r['sum_budget_us']:5.0f} us"
                 f"{'  OVER' if 'sum' in r['over_budget'] else ''}")
    overlap = (f" minus the SITL's {' + '.join(PIPELINED_PARTS)} (pipelined lockstep: they run while the "
               f"controller computes)" if r.get("pipelined") else "")
    lines.append(f"in the probed flight the SITL waited {r['sitl_wait_us']:.1f} us per tick for the reply, "
                 f"{r['handover_us']:.1f} us more than the controller's parts{overlap}: the hand-over between the "
                 f"processes (wake-ups, scheduling, their loops)")
    cl, ip, ls = r["compute_limit_rtf"], r["inprocess_rtf"], r["lockstep_rtf"]
    lines.append(f"compute limit (10 ms / sum): x{cl}")
    lines.append(f"in process ({FLIGHT_SCENARIO}): x{ip} = {ip / cl:.2f} of the compute limit")
    lines.append(f"lockstep ({FLIGHT_SCENARIO}, two processes): x{ls} = {ls / ip:.2f} of in process")
    rss = r["peak_rss_mb"]
    lines.append(f"peak RSS: foldquad-sitl {rss['sitl']} MB, foldquad-fc {rss['fc']} MB "
                 f"(the probed {PARTS_SCENARIO} flight, ground-station link and probe included: "
                 f"{r['mission_peak_rss_mb']['sitl']} / {r['mission_peak_rss_mb']['fc']} MB)")
    ok = r["fc_ready_s"] <= FC_READY_TARGET_S
    lines.append(f"foldquad-fc ready to fly {r['fc_ready_s']:.2f} s after its start (target <= {FC_READY_TARGET_S:g} s: "
                 f"{'met' if ok else 'NOT met'})")
    lines.append("within every budget" if not r["over_budget"] else "OVER BUDGET: " + ", ".join(r["over_budget"]))
    return "\n".join(lines)


def run_bench(*, json_output: bool = False, short: bool = False, controller: str = CONTROLLER,
              estimator: str = ESTIMATOR) -> int:
    """Entry point of ``foldquad bench tick``: print the figures; 1 when over a budget."""
    try:
        config = TickConfig(controller=controller, estimator=estimator)
        config.features()               # an unknown controller fails here, naming the choices
        r = run_tick_bench(short=short, config=config)
    except (TickBenchError, ValueError) as exc:
        print(f"foldquad bench tick: {exc}", file=sys.stderr)
        return 1
    if json_output:
        print(json.dumps({k: r[k] for k in JSON_KEYS}, indent=2))
    else:
        print(format_report(r))
    return 1 if r["over_budget"] else 0


__all__ = ["BUS_LATENCY_MS", "JSON_KEYS", "TickBenchError", "TickConfig", "flown_parts", "format_report", "part_costs_us", "run_bench", "run_tick_bench",
           "socket_round_trip_us"]
