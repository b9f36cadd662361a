"""``foldquad bench soak``: the vehicle hovering in real time under a flood of ground-station traffic.

Both processes run ``--realtime`` (the SITL paces 100 Hz ticks on the wall clock, the
controller answers the newest HIL_SENSOR), the controller serves its ground-station
links **signed** with a fresh key, and :func:`running_vehicle` connects a legitimate
ground station (pymavlink, signed) that uploads a mission, arms, takes off to 2 m and
holds. Then, for ``flood_s`` of wall time, :func:`flood` sends ``rate_hz`` messages/s
across both UDP ports: half from a *signed* sender (PARAM_REQUEST_LIST, harmless random
COMMAND_LONGs, PARAM_SETs that write MPC_ATT_Q_ROLL's value back — a real QP rebuild
each, rate-limited by the vehicle), half from an *unsigned* one (random implemented
commands with NaN/±inf/extreme parameters, incl. force-disarm, random PARAM_SETs) that
the signature check must drop. Before the flood the same length of undisturbed hover is
measured as the baseline.

Figures, each for the baseline and the flood window (same run, same machine):

* position: max |true position − (0, 0, −2 m)| per axis (SITL log, ground truth), against
  the paper's hover bounds 0.04 / 0.04 / 0.02 m;
* deadline misses: ticks whose controller compute time exceeded the 10 ms tick
  (``fc_log.arrows``); late actuator messages: ticks at which the SITL applied no fresh
  HIL_ACTUATOR_CONTROLS (``sitl_log.arrows`` ``reply_received`` = 0);
* heartbeat gaps: the longest wall time between two vehicle HEARTBEATs at the ground station;
* RSS of ``foldquad-fc`` (``/proc/<pid>/status`` VmRSS) at the flood's start and end;
* what the vehicle counted: packets accepted and rejected (unsigned, bad signature,
  replay), handler errors, queue drops, deferred PARAM_SETs.

By default both ground-station links are impaired (``foldquad-fc --gcs-impairment
loss=0.1,latency_ms=50``, both directions): the flood and the legitimate station cross the
same lossy radio.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import socket
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from foldquad_core.mavlink2 import mavlink2 as m2
from foldquad_core.signing import SigningState, key_from_passphrase, read_passphrase_file
from foldquad.bench.hostile import flood_packets, hostile_packets

REPO = Path(__file__).resolve().parent.parent.parent
#: The paper's hover bounds, m (x, y, z).
HOVER_BOUNDS_M = (0.04, 0.04, 0.02)
HOVER_ALTITUDE_M = 2.0
TICK_US = 10_000
#: Niceness of this process's threads once the vehicle runs: the flood and the legitimate
#: ground station stand for other machines on the radio, so on this one they must not take
#: CPU from the vehicle's two processes (on 2 cores a 1 000 msg/s Python sender otherwise
#: starves the real-time SITL and controller: measured 117 ms SITL tick gaps, ESC cuts).
SENDER_NICE = 10
#: Niceness of the vehicle's two processes in real time (``--nice``; best effort, needs root or
#: CAP_SYS_NICE): as on a flight computer, the control loop above everything else on the
#: machine. Without it the 10-minute soak's 2 deadline misses were both OS preemptions.
VEHICLE_NICE = -10
#: Real-time (SCHED_FIFO) priorities of the vehicle's loop threads (``--rt-priority``; best effort,
#: same permission): the niceness alone still let the scheduler preempt a tick (3 of the 5 misses
#: of the fourth 10-minute soak at nice -10). The SITL is the world: its physics tick above the
#: controller, as a real airframe is never late; on 2 cores each gets its own core anyway.
SITL_RT_PRIORITY = 60
FC_RT_PRIORITY = 50


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def lower_own_priority(nice: int) -> None:
    """Set every thread of this process to ``nice`` (Linux niceness is per thread; threads
    started later inherit their creator's). Best effort: where /proc is missing, this thread."""
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        tids = [0]
    for tid in tids:
        with contextlib.suppress(OSError):
            os.setpriority(os.PRIO_PROCESS, tid, max(nice, os.getpriority(os.PRIO_PROCESS, tid)))


def cpu_seconds(pid: int | str) -> float | None:
    """User + system CPU time of a process so far, s (/proc/<pid>/stat; None if it is gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def rss_mb(pid: int) -> float | None:
    """Resident set size of a process, MB (None if it is gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


@dataclass
class RunningVehicle:
    """A vehicle (foldquad-sitl + foldquad-fc) and the legitimate ground station's link."""

    instance: int
    run_dir: Path
    link: object                   # foldquad.gcs.VehicleLink on the GCS port
    supervisor: object
    pids: dict
    passphrase_file: Path | None
    heartbeat_wall_s: list = field(default_factory=list)

    @property
    def ports(self) -> tuple[int, int]:
        """The vehicle's local UDP ports: (GCS link, API link)."""
        return 18570 + self.instance, 14580 + self.instance

    def pump(self, seconds: float) -> None:
        """Receive for ``seconds`` (wall), recording HEARTBEAT arrival times."""
        end = time.monotonic() + seconds
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return
            m = self.link.recv(min(left, 0.1))
            if m is not None and m.get_type() == "HEARTBEAT":
                self.heartbeat_wall_s.append(time.monotonic())


#: Hover endurance of the shipped pack (``foldquad endurance``: X 8.42 min, T 7.81 min), s.
SHIPPED_PACK_ENDURANCE_S = 7.8 * 60.0


def soak_sitl_config(flight_s: float) -> dict:
    """``configs/sitl.yaml`` with a pack sized for ``flight_s`` of hover (pure but for the read).

    The shipped 2200 mAh pack hovers ~8 min: a 10-minute soak would end in the battery
    failsafes (measured: critical at t = 477 s → RTL, emergency → land), which is the
    battery working, not the links failing. The soak tests the links, so its SITL flies a
    pack of the same cells with whole multiples of the capacity, at least twice the flight.
    """
    cfg = yaml.safe_load((REPO / "configs" / "sitl.yaml").read_text())
    battery = cfg["sitl"]["battery"]
    packs = max(1, math.ceil(2.0 * float(flight_s) / SHIPPED_PACK_ENDURANCE_S))
    battery["capacity_mah"] = float(battery["capacity_mah"]) * packs
    return cfg


@contextlib.contextmanager
def running_vehicle(run_dir: Path, *, duration_s: float, realtime: bool = True, signed: bool = True,
                    speed: str = "1", attempts: int = 4, gcs_impairment: str | None = None
                    ) -> Iterator[RunningVehicle]:
    """Start both processes on a free instance; yield once the ground station hears the vehicle.

    The ground-station link's default remote is moved to a free port (where the legitimate
    ground station listens), so runs of other engineers on 14550 are not disturbed. Other
    engineers start vehicles on this machine too: an instance taken between the check and
    the bind (exit 2, "Address already in use") is retried on the next free one.
    """
    from foldquad import gcs
    from foldquad.run.orchestrator import child_argv, write_run_passphrase
    from foldquad.run.supervisor import Supervisor, find_free_instance

    run_dir.mkdir(parents=True, exist_ok=True)
    first = 0
    for attempt in range(attempts):
        instance = find_free_instance("127.0.0.1", first=first)
        gcs_port = free_udp_port()
        cfg = yaml.safe_load((REPO / "configs" / "gcs.yaml").read_text())
        cfg["links"]["gcs"]["remote_port_base"] = gcs_port
        gcs_yaml = run_dir / "gcs.yaml"
        gcs_yaml.write_text(yaml.safe_dump(cfg))
        passphrase = write_run_passphrase(run_dir) if signed else None
        sitl_yaml = run_dir / "sitl.yaml"
        sitl_yaml.write_text(yaml.safe_dump(soak_sitl_config(duration_s)))
        common = ["--instance", str(instance), "--duration-s", repr(float(duration_s)), "--out", str(run_dir),
                  "--config", str(sitl_yaml)]
        rt = ["--realtime", "--nice", str(VEHICLE_NICE)] if realtime else []
        sitl = [*common, "--scenario", "hover"] + (rt + ["--rt-priority", str(SITL_RT_PRIORITY)] if realtime
                                                   else ["--speed", speed])
        fc = [*common, "--gcs-config", str(gcs_yaml)] + (rt + ["--rt-priority", str(FC_RT_PRIORITY)] if realtime
                                                         else [])
        if passphrase is not None:
            fc += ["--signing-passphrase-file", str(passphrase)]
        if gcs_impairment is not None:
            fc += ["--gcs-impairment", gcs_impairment, "--seed", "1"]
        with Supervisor(run_dir, log_tail_lines=20) as sup:
            pids = {"sitl": sup.start("sitl", child_argv("sitl", sitl)),
                    "fc": sup.start("fc", child_argv("fc", fc))}
            signing = None if passphrase is None else SigningState.from_passphrase_file(passphrase, persist=False)
            with gcs.VehicleLink(f"udpin:127.0.0.1:{gcs_port}", log=lambda s: None, signing=signing) as link:
                exits, t_end = [], time.monotonic() + 60.0
                while time.monotonic() < t_end and not exits:
                    try:
                        link.wait_heartbeat(1.0)
                        break
                    except gcs.GcsError:
                        exits = sup.poll()
                else:
                    if not exits:
                        raise RuntimeError("vehicle did not come up within 60 s")
                if not exits:
                    yield RunningVehicle(instance, run_dir, link, sup, pids, passphrase)
                    return
        logs = "\n".join(e.describe() for e in exits)
        if "Address already in use" not in logs or attempt == attempts - 1:
            raise RuntimeError("vehicle did not come up:\n" + logs)
        first = instance + 1


#: The SITL's line when a lockstep speed change took effect (foldquad_sitl.sitl_process), ``{speed}``
#: being ``1`` or ``max``.
SPEED_CHANGE_LINE = "lockstep speed {speed} from t = "
#: The signal that asks a lockstep foldquad-sitl for each speed.
SPEED_SIGNALS = {"1": signal.SIGUSR1, "max": signal.SIGUSR2}


def lockstep_speed_from_now(sitl_pid: int, sitl_log: Path, speed: str, pump: Callable[[float], None],
                            timeout_s: float = 10.0) -> None:
    """Ask the lockstep SITL ``sitl_pid`` to pace at real time (``"1"``: SIGUSR1) or as fast as it
    goes (``"max"``: SIGUSR2) from its next tick, and wait for its line saying so in ``sitl_log``,
    calling ``pump(seconds)`` meanwhile (a ground-station link's receive, say).

    Raises
    ------
    RuntimeError
        The line did not come within ``timeout_s``.
    """
    line = SPEED_CHANGE_LINE.format(speed=speed)

    def seen() -> int:
        return sitl_log.read_text(errors="replace").count(line) if sitl_log.exists() else 0

    before = seen()
    os.kill(sitl_pid, SPEED_SIGNALS[speed])
    t_end = time.monotonic() + timeout_s
    while seen() <= before:
        if time.monotonic() > t_end:
            raise RuntimeError(f"the SITL did not switch to speed {speed} within {timeout_s:g} s ({sitl_log.name})")
        pump(0.05)


def real_time_from_now(v: RunningVehicle, timeout_s: float = 10.0) -> None:
    """Switch a lockstep vehicle started at ``--speed max`` to real time (SIGUSR1 to its SITL) and
    wait for the SITL's line saying it did: what follows is paced at the wall clock's speed, as a
    by-hand vehicle at ``--speed 1`` (a take-off fast-forwarded, then the real-time part)."""
    lockstep_speed_from_now(v.pids["sitl"], v.run_dir / "sitl.log", "1", v.pump, timeout_s)


def take_off_and_hold(v: RunningVehicle, mission_items: Sequence, timeout_s: float = 40.0) -> None:
    """Upload ``mission_items`` (not flown: kept to check it stays intact), arm, take off to 2 m, hold.

    Raises
    ------
    RuntimeError
        A step was refused or the vehicle did not reach the hover.
    """
    link = v.link
    link.upload_mission(list(mission_items))
    home = link.home_amsl_m()
    if home is None:
        raise RuntimeError("no HOME_POSITION from the vehicle")
    t_end = time.monotonic() + timeout_s
    while True:        # pre-arm checks pass once the estimate has arrived and the arms are in place
        res = link.command(m2.MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0.0])
        if res.accepted:
            break
        if time.monotonic() > t_end:
            raise RuntimeError(f"arming refused: {res.result_name}")
        v.pump(0.5)
    res = link.command(m2.MAV_CMD_NAV_TAKEOFF, [0.0, 0.0, 0.0, math.nan, math.nan, math.nan,
                                                home + HOVER_ALTITUDE_M])
    if not res.accepted:
        raise RuntimeError(f"take-off refused: {res.result_name}")
    while time.monotonic() < t_end:
        v.pump(0.5)
        tel = link.telemetry
        p = tel.position_ned_m
        # the take-off is over when the vehicle says so: its STATUSTEXT, or (that one message can
        # be lost on a 10 % lossy radio: it once was) the mode it switches to, AUTO.LOITER
        done = (any("take-off complete" in t for _, t in tel.statustexts)
                or (tel.mode == "AUTO.LOITER" and tel.armed))
        if p is not None and abs(p[2] + HOVER_ALTITUDE_M) < 0.05 and done:
            return
    raise RuntimeError(f"no hover at {HOVER_ALTITUDE_M} m within {timeout_s} s (position {link.telemetry.position_ned_m})")


@dataclass
class FloodStats:
    sent: int = 0
    signed_sent: int = 0
    unsigned_sent: int = 0
    send_errors: int = 0


def flood(ports: Sequence[int], rate_hz: float, seconds: float, stop: threading.Event, stats: FloodStats, *,
          key: bytes | None, rebuild_param: tuple[bytes, float], unsigned_packets: Sequence[bytes],
          seed: int = 0) -> None:
    """Send ``rate_hz`` messages/s for ``seconds`` (see the module docstring).

    ``ports`` = (GCS link, API link). The unsigned half (``unsigned_packets``, generated
    beforehand, cycled) goes to both ports from four source addresses. The signed half is
    signed as it is sent (fresh timestamps) from one socket to the API port only: a valid
    sender becomes the telemetry peer of the socket it talks to (as on PX4), so a signed
    flood on the GCS port would take the legitimate ground station's telemetry.
    """
    rng = np.random.default_rng(seed)
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(5)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    signed_mav = m2.MAVLink(None, srcSystem=245, srcComponent=190)
    if key is not None:
        SigningState.from_key(key).attach(signed_mav)
    signed = flood_packets(rng, signed_mav, 1 << 62, harmless_commands=True, rebuild_param=rebuild_param)
    n_unsigned = len(unsigned_packets)
    per_batch = max(1, int(round(rate_hz * 0.01)))
    t0 = time.monotonic()
    k = 0
    try:
        while not stop.is_set() and time.monotonic() - t0 < seconds:
            for j in range(k, k + per_batch):
                if j % 2 == 0:
                    buf, sock, port = next(signed), socks[4], ports[1]
                    stats.signed_sent += 1
                else:
                    buf, sock, port = unsigned_packets[(j // 2) % n_unsigned], socks[j % 4], ports[(j // 2) % 2]
                    stats.unsigned_sent += 1
                try:
                    sock.sendto(buf, ("127.0.0.1", port))
                    stats.sent += 1
                except OSError:
                    stats.send_errors += 1
            k += per_batch
            # paced on the wall clock: message k is due at t0 + k / rate
            delay = t0 + k / rate_hz - time.monotonic()
            if delay > 0:
                time.sleep(delay)
    finally:
        for s in socks:
            s.close()


def _window_figures(run_dir: Path, t0_s: float, t1_s: float) -> dict:
    """Position, deadline misses and late actuator messages between simulation times t0, t1
    (from the streamed logs ``sitl_log.arrows`` / ``fc_log.arrows``)."""
    from foldquad_core.flight_log import read_flight_log

    sc = read_flight_log(run_dir / "sitl_log.arrows").columns
    t = np.asarray(sc["t_us"], dtype=float) * 1e-6
    sel = (t >= t0_s) & (t < t1_s) & np.isfinite(t)
    pos = np.column_stack([np.asarray(sc[k], dtype=float)[sel] for k in ("x_m", "y_m", "z_m")])
    err = np.abs(pos - np.array([0.0, 0.0, -HOVER_ALTITUDE_M]))
    late = int(np.sum(np.asarray(sc["reply_received"], dtype=float)[sel] < 0.5))
    fcc = read_flight_log(run_dir / "fc_log.arrows").columns
    ft = np.asarray(fcc["t_us"], dtype=float) * 1e-6
    fsel = (ft >= t0_s) & (ft < t1_s)
    cu = np.asarray(fcc["compute_us"], dtype=float)[fsel]
    stalls = machine_stalls_at_misses(ft[fsel], cu, t, np.asarray(sc["tick_wall_s"], dtype=float))
    return {"ticks": int(sel.sum()),
            # misses at which the SITL's own loop (the other process, at a higher real-time
            # priority) was held off too: a machine-wide stall, not the controller's work
            "deadline_misses_machine_stall": int(sum(stalls)),
            "max_abs_error_m": [round(float(v), 4) for v in (err.max(axis=0) if err.size else [math.nan] * 3)],
            "inside_hover_bounds": bool(err.size and np.all(err.max(axis=0) <= HOVER_BOUNDS_M)),
            "deadline_misses": int(np.sum(cu > TICK_US)),
            "compute_p99_us": round(float(np.percentile(cu, 99)), 1) if cu.size else None,
            "late_actuator_msgs": late}


#: A SITL tick that started this much later than one period after the tick before it was held off
#: (its loop waits on the wall clock, so it is otherwise on time to ~0.1 ms), s.
SITL_STALL_S = 0.005
#: How far from a late controller tick (simulation time) a SITL stall counts as the same event, s.
STALL_WINDOW_S = 0.1


def machine_stalls_at_misses(fc_t_s: np.ndarray, fc_compute_us: np.ndarray, sitl_t_s: np.ndarray,
                             sitl_tick_wall_s: np.ndarray, tick_s: float = TICK_US * 1e-6) -> list[bool]:
    """For each late controller tick (compute > one tick), whether the SITL's loop was held off
    within ``STALL_WINDOW_S`` of it (pure).

    The SITL paces its ticks on the wall clock in its own process, on the other core and at a
    higher real-time priority in the soak; when it starts a tick more than ``SITL_STALL_S``
    after one period past the previous one, something outside both processes held the machine
    (the hypervisor taking the virtual CPUs, or the kernel). A controller miss at that moment
    is that stall, not the controller's own work.
    """
    late = np.diff(sitl_tick_wall_s) - np.diff(sitl_t_s)
    stall_t = sitl_t_s[1:][late > SITL_STALL_S]
    out = []
    for t in np.asarray(fc_t_s)[np.asarray(fc_compute_us) > tick_s * 1e6]:
        out.append(bool(stall_t.size and np.min(np.abs(stall_t - t)) <= STALL_WINDOW_S))
    return out


def host_steal_s() -> float | None:
    """CPU time the hypervisor took from this VM so far, over all CPUs (``steal`` of
    /proc/stat, s); None where it is not reported."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()
        return int(fields[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def rss_figures(samples: Sequence[tuple[float, float | None]]) -> dict:
    """RSS figures of the flood from ``(seconds since its start, MB)`` samples (pure).

    ``growth`` is end − start (the target); ``second_half_growth`` is the growth over the
    second half of the flood, which tells a leak (it grows on) from a warm-up (allocator
    arenas, caches and bounded tables filling once, then flat).
    """
    good = [(t, r) for t, r in samples if r is not None]
    if len(good) < 2:
        return {"flood_start": good[0][1] if good else None, "flood_end": None, "max": None, "growth": None,
                "second_half_growth": None, "samples": [[round(t, 1), r] for t, r in good]}
    t_end = good[-1][0]
    mid = min(good, key=lambda tr: abs(tr[0] - t_end / 2.0))
    return {"flood_start": good[0][1], "flood_end": good[-1][1], "max": max(r for _, r in good),
            "growth": round(good[-1][1] - good[0][1], 2),
            "second_half_growth": round(good[-1][1] - mid[1], 2),
            "samples": [[round(t, 1), round(r, 2)] for t, r in good]}


def soak_verdict(r: dict) -> dict[str, bool]:
    """Each of the issue's targets, met or not (pure): RSS growth <= 20 MB, heartbeat gaps
    <= 1.5 s, 0 deadline misses, inside the hover bounds, still armed with the mission intact."""
    f = r.get("during_flood", {})
    a = r.get("after_flood", {})
    growth = r.get("fc_rss_mb", {}).get("growth")
    return {"rss_growth_le_20mb": growth is not None and growth <= 20.0,
            "heartbeat_gap_le_1_5s": (r.get("heartbeat_gap_max_s", {}).get("flood") or math.inf) <= 1.5,
            "zero_deadline_misses": f.get("deadline_misses") == 0,
            "inside_hover_bounds": bool(f.get("inside_hover_bounds")),
            "armed_and_mission_intact": bool(a.get("armed")) and bool(a.get("mission_intact"))}


def _max_gap(times: list[float], t0: float, t1: float) -> float:
    ts = [t for t in times if t0 <= t <= t1]
    edges = [t0, *ts, t1]
    return round(max(b - a for a, b in zip(edges, edges[1:])), 3)


#: Lockstep soak: simulated seconds added to the SITL's duration cap for a take-off at --speed max.
FAST_TAKE_OFF_CAP_S = 300.0


def run_soak(out_dir: Path, *, flood_s: float = 600.0, baseline_s: float | None = None, rate_hz: float = 1000.0,
             seed: int = 0, realtime: bool = True, gcs_impairment: str | None = "loss=0.1,latency_ms=50",
             stall_probe: bool | None = None) -> dict:
    """Fly, measure a baseline, flood, measure; returns the figures (see the module docstring).

    ``stall_probe`` (default: in real time): one machine-stall probe per CPU runs beside the
    vehicle (:mod:`foldquad.bench.machine_stalls`), and every deadline miss is checked against
    the stalls they saw.

    ``realtime`` False: lockstep at ``--speed 1`` instead (the simulation waits for the
    controller): what is left is the link's effect, without this machine's scheduling —
    the in-suite short version, on 2 cores shared by several engineers. Its take-off runs at
    ``--speed max`` and the SITL is switched to real time once the vehicle holds
    (:func:`real_time_from_now`).
    ``gcs_impairment``: ``foldquad-fc --gcs-impairment`` (both directions of both links: the
    flood and the legitimate ground station cross the same radio); None = perfect links.
    The ground station asks for HEARTBEAT at 4 Hz (SET_MESSAGE_INTERVAL): at PX4's 1 Hz, 10 %
    loss alone makes a 2 s gap every ~10 s, whatever the vehicle does.
    """
    from foldquad.gcs.mission_files import MISSIONS_DIR, read_mission_file

    baseline_s = min(flood_s, 60.0) if baseline_s is None else baseline_s
    items = list(read_mission_file(MISSIONS_DIR / "square_4m.txt").items)
    # the SITL's duration, a cap (the run is stopped once the checks after the flood are done):
    # take-off and hold ~15 s, baseline, flood, checks ~5 s, margin for a loaded machine
    duration = 30.0 + baseline_s + flood_s + 20.0
    report: dict = {"flood_s": flood_s, "baseline_s": baseline_s, "rate_hz": rate_hz,
                    "mode": "realtime" if realtime else "lockstep --speed 1 (the take-off at max)",
                    "impairment": gcs_impairment or "none"}
    # the unsigned half of the flood, made before the vehicle starts (on 2 shared cores, CPU
    # taken from a hovering real-time vehicle shows up as a stall): cycled during the flood
    unsigned = hostile_packets(min(int(rate_hz * flood_s / 2) + 1, 50_000), seed + 1)
    probes = None
    if stall_probe if stall_probe is not None else realtime:
        from foldquad.bench.machine_stalls import ProbeSet
        probes = ProbeSet(out_dir, duration + 120.0)
    try:
        _fly_soak(report, out_dir, duration, realtime, gcs_impairment, items, baseline_s, flood_s, rate_hz,
                  unsigned, seed)
    finally:
        if probes is not None:
            _attribute_misses(report, out_dir, probes.finish())
    return report


def _attribute_misses(report: dict, out_dir: Path, probes: list[dict]) -> None:
    """The probes' summary, and which of the controller's listed misses fell in a stall they saw."""
    from foldquad.bench.machine_stalls import misses_in_gaps, summarize

    report["machine_stalls"] = summarize(probes)
    try:
        misses = json.loads((out_dir / "fc_summary.json").read_text()).get("deadline_miss_list") or []
    except (OSError, ValueError):
        return
    flags = misses_in_gaps(misses, probes)
    report["deadline_miss_list"] = [{**m, "in_machine_stall": f} for m, f in zip(misses, flags)]
    window = report.get("flood_window_sim_s")
    if window is not None:
        inside = [f for m, f in zip(misses, flags) if window[0] <= m["t_s"] < window[1]]
        report.setdefault("during_flood", {})["deadline_misses_in_probe_stalls"] = sum(inside)


def _fly_soak(report: dict, out_dir: Path, duration: float, realtime: bool, gcs_impairment: str | None,
              items: list, baseline_s: float, flood_s: float, rate_hz: float, unsigned: list, seed: int) -> None:
    """The soak's flight, filling ``report`` (see :func:`run_soak`)."""
    # lockstep: the take-off at --speed max (13.6 s of simulation in ~1-2 s), then real time
    # (SIGUSR1): the duration cap gets the simulated time the ground station's wall-clock steps
    # (upload, arming) take at max
    with running_vehicle(out_dir, duration_s=duration if realtime else duration + FAST_TAKE_OFF_CAP_S,
                         realtime=realtime, gcs_impairment=gcs_impairment, speed="max") as v:
        if gcs_impairment is not None:
            v.link.set_message_interval(m2.MAVLINK_MSG_ID_HEARTBEAT, 4.0)
        # the vehicle's processes are started: from here this process's threads (the
        # ground station and, started below, the flood) yield the CPU to them
        lower_own_priority(SENDER_NICE)
        take_off_and_hold(v, items)
        if not realtime:
            real_time_from_now(v)
        link = v.link
        att_q_roll = link.param_get("MPC_ATT_Q_ROLL").value
        key = key_from_passphrase(read_passphrase_file(v.passphrase_file))
        v.pump(3.0)
        tb0_wall, tb0_sim = time.monotonic(), link.telemetry.vehicle_time_s
        v.pump(baseline_s)
        tf0_wall, tf0_sim = time.monotonic(), link.telemetry.vehicle_time_s
        rss0 = rss_mb(v.pids["fc"])
        cpu0 = {name: cpu_seconds(pid) for name, pid in (*v.pids.items(), ("bench", "self"))}
        steal0 = host_steal_s()
        stats, stop = FloodStats(), threading.Event()
        th = threading.Thread(target=flood, args=(v.ports, rate_hz, flood_s, stop, stats),
                              kwargs={"key": key, "rebuild_param": (b"MPC_ATT_Q_ROLL", float(att_q_roll)),
                                      "unsigned_packets": unsigned, "seed": seed}, daemon=True)
        th.start()
        rss_samples = [(0.0, rss0)]
        last_rss = time.monotonic()
        while th.is_alive():
            v.pump(0.5)
            if time.monotonic() - last_rss >= 5.0:
                last_rss = time.monotonic()
                rss_samples.append((last_rss - tf0_wall, rss_mb(v.pids["fc"])))
        th.join()
        tf1_wall, tf1_sim = time.monotonic(), link.telemetry.vehicle_time_s
        rss1 = rss_mb(v.pids["fc"])
        cpu1 = {name: cpu_seconds(pid) for name, pid in (*v.pids.items(), ("bench", "self"))}
        steal1 = host_steal_s()
        # CPU time the hypervisor took from this VM's CPUs during the flood (all CPUs together)
        report["host_steal_s_during_flood"] = (round(steal1 - steal0, 2) if steal0 is not None and steal1 is not None
                                               else None)
        # share of one core each process used during the flood (2 cores = 200 %)
        report["cpu_percent_during_flood"] = {
            name: (round(100.0 * (cpu1[name] - cpu0[name]) / (tf1_wall - tf0_wall), 1)
                   if cpu0.get(name) is not None and cpu1.get(name) is not None else None) for name in cpu0}
        with contextlib.suppress(OSError):
            report["load_average_at_end"] = round(os.getloadavg()[0], 2)
        # afterwards: the legitimate station still gets a heartbeat and a command answer within 1 s
        t = time.monotonic()
        link.send_heartbeat()
        hb = link.wait_for(lambda m: m.get_type() == "HEARTBEAT", 1.0)
        hb_s = time.monotonic() - t
        t = time.monotonic()
        ack = link.command(m2.MAV_CMD_REQUEST_MESSAGE, [float(m2.MAVLINK_MSG_ID_AUTOPILOT_VERSION)],
                           final_timeout_s=1.0)
        cmd_s = time.monotonic() - t
        down = link.download_mission()
        mission_intact = [(i.command, i.x, i.y, i.z) for i in down] == [(i.command, i.x, i.y, i.z) for i in items]
        report["after_flood"] = {"heartbeat_s": round(hb_s, 3) if hb is not None else None,
                                 "command_ack_s": round(cmd_s, 3), "command_result": ack.result_name,
                                 "mission_intact": mission_intact, "armed": link.telemetry.armed}
        report["flood"] = {"sent": stats.sent, "signed": stats.signed_sent, "unsigned": stats.unsigned_sent,
                           "send_errors": stats.send_errors, "achieved_rate_hz": round(stats.sent / (tf1_wall - tf0_wall), 1)}
        report["heartbeat_gap_max_s"] = {"baseline": _max_gap(v.heartbeat_wall_s, tb0_wall, tf0_wall),
                                         "flood": _max_gap(v.heartbeat_wall_s, tf0_wall, tf1_wall)}
        report["fc_rss_mb"] = rss_figures(rss_samples + [(tf1_wall - tf0_wall, rss1)])
        # end the run normally now that the checks are done: SIGTERM asks the SITL to stop as its
        # duration would (the tick in progress ends, both logs are flushed, its POWEROFF heartbeat
        # ends the controller, both exit 0). Waiting out the duration's margin instead cost the
        # suite's short version ~35 s of an idle hover (issue 19)
        v.supervisor.signal("sitl", signal.SIGTERM)
        outcome = v.supervisor.run(timeout_s=60.0, linger_s=5.0, grace_s=1.0)
        report["processes_ok"] = outcome.ok
        if not outcome.ok:
            report["processes_message"] = outcome.message
            return
    report["baseline"] = _window_figures(out_dir, tb0_sim, tf0_sim)
    report["during_flood"] = _window_figures(out_dir, tf0_sim, tf1_sim)
    report["flood_window_sim_s"] = [tf0_sim, tf1_sim]
    fc_sum = json.loads((out_dir / "fc_summary.json").read_text())
    g = fc_sum.get("gcs_link", {})
    report["radios"] = fc_sum.get("gcs_impairment")
    report["fc_gc"] = fc_sum.get("gc")
    c = fc_sum.get("counters", {})
    report["fc_deadline_misses"] = {k: c.get(k) for k in ("deadline_misses", "deadline_misses_preempted",
                                                          "deadline_misses_page_faults",
                                                          "deadline_misses_during_rebuild", "deadline_misses_blocked",
                                                          "deadline_misses_not_running")}
    report["battery_at_end"] = fc_sum.get("battery")
    with contextlib.suppress(OSError, ValueError):
        sitl_sum = json.loads((out_dir / "sitl_summary.json").read_text())
        # the SITL held off itself (a frozen VM): the world paused instead of cutting the motors
        report["sitl_pauses"] = {"clock_pauses": sitl_sum.get("counters", {}).get("clock_pauses"),
                                 "paused_s": sitl_sum.get("paused_s"), "max_pause_s": sitl_sum.get("max_pause_s"),
                                 "esc_signal_losses": sitl_sum.get("counters", {}).get("esc_signal_losses")}
    report["fc_failsafes"] = [line for line in (out_dir / "fc.log").read_text(errors="replace").splitlines()
                              if "failsafe" in line or "failure" in line][:20]   # collector pauses in the controller (foldquad_core.gc_pauses)
    report["vehicle_counted"] = {"signing": g.get("signing"), "handler_errors": fc_sum.get("handler_errors"),
                                 **{k: g.get("counters", {}).get(k) for k in (
                                     "received", "commands", "param_sets", "deferred_param_sets", "queue_dropped",
                                     "queue_peak", "bad_data", "signature_rejected")},
                                 "dedupe_entries": g.get("dedupe_entries")}
    return


def format_report(r: dict) -> str:
    if not r.get("processes_ok", False):
        return f"soak FAILED: {r.get('processes_message')}\n" + json.dumps(r, indent=2)
    b, f = r["baseline"], r["during_flood"]
    rss = r["fc_rss_mb"]
    a = r["after_flood"]
    c = r["vehicle_counted"]
    s = c["signing"] or {}
    lines = [
        f"soak ({r['mode']}): {r['flood_s']:.0f} s hover under {r['flood']['achieved_rate_hz']} msg/s "
        f"({r['flood']['sent']} sent: {r['flood']['signed']} signed, {r['flood']['unsigned']} unsigned); "
        f"baseline {r['baseline_s']:.0f} s before it; link impairment: {r['impairment']}",
        "                        baseline      flood",
        f"  max |err| x y z m    {b['max_abs_error_m']}  {f['max_abs_error_m']}  (bounds {list(HOVER_BOUNDS_M)}; "
        f"inside: {b['inside_hover_bounds']} / {f['inside_hover_bounds']})",
        f"  deadline misses      {b['deadline_misses']:<13} {f['deadline_misses']}  (of {b['ticks']} / {f['ticks']} ticks; "
        f"compute p99 {b['compute_p99_us']} / {f['compute_p99_us']} us)",
        f"  late actuator msgs   {b['late_actuator_msgs']:<13} {f['late_actuator_msgs']}",
        f"  heartbeat gap max s  {r['heartbeat_gap_max_s']['baseline']:<13} {r['heartbeat_gap_max_s']['flood']}  (target <= 1.5)",
        f"  fc RSS MB            start {rss['flood_start']:.1f}  end {rss['flood_end']:.1f}  max {rss['max']:.1f}  "
        f"growth {rss['growth']} (target <= 20; second half {rss.get('second_half_growth')})",
        f"  after the flood: heartbeat in {a['heartbeat_s']} s, command {a['command_result']} in "
        f"{a['command_ack_s']} s, mission intact {a['mission_intact']}, armed {a['armed']}",
        f"  vehicle counted: {c['received']} accepted, {c['commands']} commands, {c['param_sets']} PARAM_SETs "
        f"({c['deferred_param_sets']} rebuilds applied), signing rejected unsigned {s.get('unsigned')} / "
        f"bad signature {s.get('bad_signature')} / replay {s.get('replay')}, queue peak {c['queue_peak']} "
        f"dropped {c['queue_dropped']}, dedupe entries {c['dedupe_entries']}, handler errors {c['handler_errors']}",
    ]
    dm = r.get("fc_deadline_misses") or {}
    if dm:
        lines.append(f"  fc deadline misses over the whole run: {dm.get('deadline_misses')}, of which the OS "
                     f"preempted the control thread in {dm.get('deadline_misses_preempted')}, it blocked in "
                     f"{dm.get('deadline_misses_blocked')}, page faults in {dm.get('deadline_misses_page_faults')}, "
                     f"it was not running though never switched out in {dm.get('deadline_misses_not_running')}, "
                     f"a QP rebuild in progress in {dm.get('deadline_misses_during_rebuild')}; "
                     f"battery at the end {r.get('battery_at_end')}")
    ms = r.get("machine_stalls")
    if ms:
        from foldquad.bench.machine_stalls import format_summary
        lines.append("  " + format_summary(ms))
        if "deadline_misses_in_probe_stalls" in f:
            lines.append(f"  flood misses inside a stall the probes saw: {f['deadline_misses_in_probe_stalls']} of "
                         f"{f['deadline_misses']}")
    if "deadline_misses_machine_stall" in f:
        lines.append(f"  flood misses during a machine-wide stall (the SITL's loop held off too): "
                     f"{f['deadline_misses_machine_stall']} of {f['deadline_misses']}; host steal during the flood "
                     f"{r.get('host_steal_s_during_flood')} s of CPU")
    sp = r.get("sitl_pauses")
    if sp:
        lines.append(f"  SITL held off itself: {sp['clock_pauses']} world pauses, {sp['paused_s']} s in all, longest "
                     f"{sp['max_pause_s']} s; ESC signal losses {sp['esc_signal_losses']}")
    if r.get("fc_failsafes"):
        lines.append("  fc failsafes / failures: " + " | ".join(r["fc_failsafes"]))
    if r.get("cpu_percent_during_flood"):
        lines.append(f"  CPU during the flood (% of one core): {r['cpu_percent_during_flood']}, "
                     f"load average at the end {r.get('load_average_at_end')}")
    g = r.get("fc_gc") or {}
    if g:
        lines.append(f"  fc collector: {g['collections']} runs per generation, longest {g['max_ms']} ms, "
                     f"{g['long_pauses']} of >= {g['long_pause_ms']} ms ({g['frozen_objects']} start-up objects frozen)")
    verdict = soak_verdict(r)
    lines.append("  targets: " + ", ".join(f"{k} {'met' if ok else 'MISSED'}" for k, ok in verdict.items()))
    return "\n".join(lines)
