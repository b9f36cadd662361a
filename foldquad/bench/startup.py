"""``foldquad bench startup``: how long ``foldquad-fc`` takes from its start to ready to fly.

"Ready" is the controller's HIL connection: it builds everything first (configuration, the
controller and its QPs, the commander, the ground-station links, the estimator, the log
writer's first-use costs) and connects last (``firmware_model/fc_process.py``, ``main``).
This process plays the SITL's listening socket; at the accept it reads the child's own CPU
time (utime + stime, ``/proc/<pid>/stat``), then closes the connection (the controller ends:
the SITL vanished).

Wall time depends on the machine's load (the child competes for a CPU); the CPU time much
less, so the report gives both, per run and as medians, with the load average.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

#: foldquad-fc is ready to fly within this of its start (issue 19), s.
FC_READY_TARGET_S = 1.0


class StartupBenchError(RuntimeError):
    """The controller did not connect (the message says how long was waited)."""


@dataclass(frozen=True)
class StartSample:
    """One start of ``foldquad-fc``."""

    wall_s: float          # start (just before the spawn) -> the HIL connection accepted
    cpu_s: float | None    # the child's own CPU up to the accept (None: no /proc on this OS)


def _child_cpu_s(pid: int) -> float | None:
    """utime + stime of a live process, s (Linux ``/proc``); None elsewhere."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    # after the command name: state is field 3, utime and stime are fields 14 and 15 (proc(5))
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def fc_start(timeout_s: float = 30.0, fc_args: Sequence[str] = ()) -> StartSample:
    """Start ``foldquad-fc`` (ground-station mode, as ``make run``; extra ``fc_args``) on a free
    instance against a listening socket; the wall and CPU time to its HIL connection.

    Raises
    ------
    StartupBenchError
        No connection within ``timeout_s``.
    """
    from foldquad.run.supervisor import find_free_instance
    from foldquad_core.hil.link_config import load_link_config
    from foldquad_core.hil.stream import accept, hil_port, listen

    link, _ = load_link_config()
    instance = find_free_instance(link.bind_address)
    server = listen(link.bind_address, hil_port(instance))
    with tempfile.TemporaryDirectory(prefix="foldquad-bench-startup-") as log_dir:
        t0 = time.monotonic()
        proc = subprocess.Popen([sys.executable, "-m", "firmware_model.fc_process", "--instance", str(instance),
                                 "--log-dir", log_dir, *fc_args],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            conn = accept(server, timeout_s)
            wall = time.monotonic() - t0
            cpu = _child_cpu_s(proc.pid)
            conn.close()
        except TimeoutError:
            raise StartupBenchError(f"foldquad-fc did not connect within {timeout_s:g} s") from None
        finally:
            server.close()
            try:
                proc.wait(10.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    return StartSample(wall, cpu)


def measure(runs: int = 5, timeout_s: float = 30.0) -> dict:
    """``runs`` starts one after the other; per-run figures, medians and the load average."""
    if runs < 1:
        raise ValueError(f"runs must be >= 1, got {runs}")
    load_before = os.getloadavg()
    samples = [fc_start(timeout_s) for _ in range(runs)]
    cpus = [s.cpu_s for s in samples if s.cpu_s is not None]
    wall_median = statistics.median(s.wall_s for s in samples)
    return {
        "runs": [asdict(s) for s in samples],
        "wall_median_s": round(wall_median, 3),
        "wall_min_s": round(min(s.wall_s for s in samples), 3),
        "cpu_median_s": round(statistics.median(cpus), 3) if cpus else None,
        "target_s": FC_READY_TARGET_S,
        "met": wall_median <= FC_READY_TARGET_S,
        "load_average": [round(x, 2) for x in load_before],
        "bytecode_cached": not sys.dont_write_bytecode,
    }


def format_report(r: dict) -> str:
    lines = [f"foldquad-fc start -> ready to fly (HIL connection, everything built), {len(r['runs'])} runs, "
             f"load average {' / '.join(f'{x:.2f}' for x in r['load_average'])}:"]
    for k, s in enumerate(r["runs"], 1):
        cpu = "-" if s["cpu_s"] is None else f"{s['cpu_s']:.2f}"
        lines.append(f"  run {k}: wall {s['wall_s']:.3f} s, CPU {cpu} s")
    cpu = "-" if r["cpu_median_s"] is None else f"{r['cpu_median_s']:.2f}"
    lines.append(f"  median wall {r['wall_median_s']:.3f} s (least {r['wall_min_s']:.3f} s), median CPU {cpu} s; "
                 f"target <= {r['target_s']:g} s: {'met' if r['met'] else 'NOT met'}")
    if not r["bytecode_cached"]:
        lines.append("  (PYTHONDONTWRITEBYTECODE is set: modules whose .pyc is missing are compiled at every start)")
    return "\n".join(lines)


def run_bench(*, json_output: bool = False, runs: int = 5) -> dict:
    r = measure(runs)
    print(json.dumps(r, indent=2) if json_output else format_report(r))
    return r
