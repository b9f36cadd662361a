"""`foldquad run` as a user runs it: exit codes, the culprit named when a process dies,
no process left behind, config errors before anything starts."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.mavlink

#: How long `foldquad run` may take to notice a dead child and stop the other (the issue).
FAILURE_EXIT_S = 2.0


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie still answers kill(0): look at its state
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _start_run(out: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "foldquad.cli", "run", "--out", str(out),
                             "--duration-s", "120", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for_lockstep(out: Path, run: subprocess.Popen, timeout_s: float = 60.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        assert run.poll() is None, run.communicate()
        try:
            pids = json.loads((out / "processes.json").read_text())["pids"]
            if "lockstep from tick" in (out / "sitl.log").read_text():
                return pids
        except (OSError, ValueError, KeyError):
            pass
        time.sleep(0.05)
    raise AssertionError("the run did not reach lockstep")


@pytest.mark.parametrize("victim, role", [("fc", "controller (foldquad-fc)"), ("sitl", "simulator (foldquad-sitl)")])
def test_killed_process_is_named_and_nothing_is_left(tmp_path, victim, role):
    out = tmp_path / "run"
    run = _start_run(out)
    try:
        pids = _wait_for_lockstep(out, run)
        time.sleep(0.3)   # mid-run
        t_kill = time.monotonic()
        os.kill(pids[victim], signal.SIGKILL)
        _, err = run.communicate(timeout=30)
        elapsed = time.monotonic() - t_kill
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
    # THEN foldquad run fails, fast, naming the killed process and the reason
    assert run.returncode != 0
    assert elapsed < FAILURE_EXIT_S, elapsed
    assert role in err and "SIGKILL" in err, err
    # AND neither child survives
    for name, pid in pids.items():
        assert not _alive(pid), f"{name} (pid {pid}) is still running"


def test_ctrl_c_stops_both(tmp_path):
    out = tmp_path / "run"
    run = _start_run(out)
    try:
        pids = _wait_for_lockstep(out, run)
        t0 = time.monotonic()
        run.send_signal(signal.SIGINT)
        run.communicate(timeout=30)
        elapsed = time.monotonic() - t0
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
    assert run.returncode != 0
    assert elapsed < FAILURE_EXIT_S + 1.0   # SIGTERM grace 1 s inside the supervisor
    for name, pid in pids.items():
        assert not _alive(pid), f"{name} (pid {pid}) is still running"


def test_unknown_scenario_is_a_config_error(tmp_path):
    r = subprocess.run([sys.executable, "-m", "foldquad.cli", "run", "--scenario", "no_such_scenario",
                        "--out", str(tmp_path / "x")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert "no_such_scenario" in r.stderr and "Traceback" not in r.stderr


def test_run_prints_where_results_are(tmp_path):
    out = tmp_path / "short"
    r = subprocess.run([sys.executable, "-m", "foldquad.cli", "run", "--scenario", "hover", "--out", str(out),
                        "--duration-s", "9"],
                       capture_output=True, text=True, timeout=120)
    # 9 s of hover: settled from 8 s, inside the paper's bounds, no T segment to check
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"results in {out}/" in r.stdout
    s = json.loads((out / "summary.json").read_text())
    assert s["mode"] == "lockstep" and s["scenario"] == "hover"
