"""Machine-stall probe: how long this machine holds off a thread that asks for nothing but
the CPU (``foldquad bench stalls``, and beside the soak).

One process per CPU, pinned to it, at real-time priority ``PROBE_RT_PRIORITY`` (above the
vehicle's, so no process of this machine can preempt it; best effort: without the
permission it runs at normal priority and says so), sleeps ``PERIOD_S`` in a loop and
records every wake-up that came more than ``STALL_S`` late: when (CLOCK_MONOTONIC, the
clock every process shares), how long, how much CPU the thread was charged meanwhile and
whether this kernel switched it out. Separate processes, not threads, so that one probe
held off with the interpreter lock cannot make another look stalled.

A gap the probe saw with no context switch is time the machine did not give to any thread
on that CPU: on a virtual machine the hypervisor running something else on the physical
core (steal), or interrupts. A controller tick that overlaps such a gap was late for that
reason, not for its own work (:func:`misses_in_gaps`).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

#: SCHED_FIFO priority of the probes: above the soak's SITL (60) and controller (50).
PROBE_RT_PRIORITY = 90
#: The probe's sleep, s.
PERIOD_S = 0.001
#: A wake-up later than this after the previous one is a stall, s (a 1 ms sleep wakes within
#: ~0.1 ms on an idle core).
STALL_S = 0.005
#: Stalls kept per probe (all are counted).
MAX_STALLS_LISTED = 10_000


def probe(seconds: float, cpu: int | None, rt_priority: int | None = PROBE_RT_PRIORITY) -> dict:
    """Run the probe loop in this process for ``seconds`` (or until SIGTERM/SIGINT), pinned to
    ``cpu`` (None: not pinned); returns what it saw (the keys of :func:`main`'s JSON)."""
    stop = []
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.append(True))
    if cpu is not None and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {cpu})
    why_not = None
    if rt_priority is not None:
        from foldquad_core.process_priority import set_realtime_priority
        why_not = set_realtime_priority(rt_priority)
    stalls: list[dict] = []
    n_stalls = 0
    iterations = 0
    t_end = time.monotonic() + seconds
    getrusage, thread = resource.getrusage, resource.RUSAGE_THREAD
    prev_w, prev_c = time.monotonic(), time.thread_time()
    ru = getrusage(thread)
    prev_v, prev_i = ru.ru_nvcsw, ru.ru_nivcsw
    worst = 0.0
    while not stop:
        time.sleep(PERIOD_S)
        w, c = time.monotonic(), time.thread_time()
        ru = getrusage(thread)
        iterations += 1
        gap = w - prev_w
        if gap > STALL_S:
            n_stalls += 1
            worst = max(worst, gap)
            if len(stalls) < MAX_STALLS_LISTED:
                # the sleep itself is one voluntary switch; any other switch means this kernel ran
                # something else on the CPU (none: the CPU itself was not given to this machine)
                stalls.append({"start_s": round(prev_w, 6), "gap_ms": round(gap * 1e3, 3),
                               "cpu_ms": round((c - prev_c) * 1e3, 3),
                               "switched_out": (ru.ru_nvcsw - prev_v - 1) + (ru.ru_nivcsw - prev_i) > 0})
        prev_w, prev_c, prev_v, prev_i = w, c, ru.ru_nvcsw, ru.ru_nivcsw
        if w >= t_end:
            break
    return {"cpu": cpu, "rt_priority_refused": why_not, "seconds": round(time.monotonic() - (t_end - seconds), 3),
            "iterations": iterations, "stalls": n_stalls, "max_gap_ms": round(worst * 1e3, 3), "stall_list": stalls}


def summarize(probes: Sequence[dict]) -> dict:
    """Counts of the stalls over all probes (pure): how many over 5 / 10 / 20 ms, the longest."""
    gaps = [s["gap_ms"] for p in probes for s in p.get("stall_list", [])]
    return {"probes": len(probes), "seconds": max((p.get("seconds", 0.0) for p in probes), default=0.0),
            "stalls_over_5ms": sum(g > 5.0 for g in gaps), "stalls_over_10ms": sum(g > 10.0 for g in gaps),
            "stalls_over_20ms": sum(g > 20.0 for g in gaps), "max_gap_ms": max(gaps, default=0.0),
            "rt_priority_refused": [p["rt_priority_refused"] for p in probes if p.get("rt_priority_refused")]}


def misses_in_gaps(misses: Sequence[dict], probes: Sequence[dict], slack_s: float = 0.001) -> list[bool]:
    """For each late tick ``{"monotonic_start_s", "compute_us"}`` (fc_summary.json
    ``deadline_miss_list``), whether a probe's stall overlaps it, within ``slack_s`` (pure)."""
    spans = [(s["start_s"], s["start_s"] + s["gap_ms"] * 1e-3) for p in probes for s in p.get("stall_list", [])]
    out = []
    for m in misses:
        a = m["monotonic_start_s"]
        b = a + m["compute_us"] * 1e-6
        out.append(any(lo - slack_s <= b and a <= hi + slack_s for lo, hi in spans))
    return out


class ProbeSet:
    """One probe process per CPU, started now, stopped (and read) by :meth:`finish`."""

    def __init__(self, out_dir: Path, seconds: float, cpus: Sequence[int] | None = None) -> None:
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        if cpus is None:
            cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else [None]
        self.files = []
        self.procs = []
        for cpu in cpus:
            f = self.out_dir / f"stall_probe_cpu{cpu}.json"
            self.files.append(f)
            self.procs.append(subprocess.Popen(
                [sys.executable, "-m", "foldquad.bench.machine_stalls", "--probe-cpu", str(cpu),
                 "--seconds", repr(float(seconds)), "--out", str(f)],
                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True))

    def finish(self, timeout_s: float = 10.0) -> list[dict]:
        """Stop the probes (SIGTERM) and return what each saw."""
        for p in self.procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        out = []
        for p, f in zip(self.procs, self.files):
            try:
                p.wait(timeout_s)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
            try:
                out.append(json.loads(f.read_text()))
            except (OSError, ValueError):
                out.append({"error": (p.stderr.read() if p.stderr else "")[-500:], "stall_list": []})
        return out


def format_summary(s: dict) -> str:
    refused = f"; real-time priority refused: {s['rt_priority_refused'][0]}" if s["rt_priority_refused"] else ""
    return (f"machine stalls seen by {s['probes']} probe(s) (one per CPU, SCHED_FIFO {PROBE_RT_PRIORITY}, "
            f"{PERIOD_S * 1e3:g} ms sleeps) over {s['seconds']:.0f} s: {s['stalls_over_5ms']} over 5 ms, "
            f"{s['stalls_over_10ms']} over 10 ms, {s['stalls_over_20ms']} over 20 ms, longest "
            f"{s['max_gap_ms']:.1f} ms{refused}")


def run_stall_probe(seconds: float, out_dir: Path) -> dict:
    """``foldquad bench stalls``: every CPU probed for ``seconds``; the summary and the probes."""
    probes = ProbeSet(out_dir, seconds)
    time.sleep(seconds + 0.5)
    got = probes.finish()
    return {"summary": summarize(got), "probes": got}


def main(argv: Sequence[str] | None = None) -> int:
    """One probe (the child process of :class:`ProbeSet`): JSON to ``--out``."""
    p = argparse.ArgumentParser(prog="python -m foldquad.bench.machine_stalls")
    p.add_argument("--probe-cpu", type=int, default=None)
    p.add_argument("--seconds", type=float, required=True)
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    result = probe(args.seconds, args.probe_cpu)
    tmp = Path(args.out + ".tmp")
    tmp.write_text(json.dumps(result))
    os.replace(tmp, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
