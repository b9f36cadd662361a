"""`foldquad bench startup` (foldquad/bench/startup.py) runs and says what it measured; what the
controller's start leaves for later stays left. Timings are not asserted (a shared 2-core
machine): the figures' shape and the modules a start loads are."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from foldquad.cli import main
from test_clients import free_udp_port

REPO = Path(__file__).resolve().parent.parent


@pytest.mark.mavlink
def test_the_bench_starts_the_controller_and_prints_wall_and_cpu(capsys):
    # GIVEN two starts of foldquad-fc against a listening socket
    rc = main(["bench", "startup", "--runs", "2", "--json"])
    r = json.loads(capsys.readouterr().out)
    # THEN per run a wall time and (Linux) the child's CPU, positive and finite; the median is
    # one of the two-run mean's kind (statistics.median of two = their mean); exit 0 iff met
    assert len(r["runs"]) == 2
    walls = [s["wall_s"] for s in r["runs"]]
    assert all(math.isfinite(w) and 0.0 < w < 30.0 for w in walls)
    assert r["wall_median_s"] == pytest.approx(sum(walls) / 2, abs=1e-3)
    if sys.platform.startswith("linux"):
        # the child's own CPU up to the connection: some work was done, and no more than its wall
        # time allows on 2 CPUs (+ one 10 ms clock tick of /proc's resolution)
        assert all(0.0 < s["cpu_s"] <= 2 * s["wall_s"] + 0.01 for s in r["runs"])
    assert r["target_s"] == 1.0 and r["met"] == (r["wall_median_s"] <= 1.0)
    assert rc == (0 if r["met"] else 1)
    assert len(r["load_average"]) == 3


def test_bad_runs_is_a_usage_error(capsys):
    assert main(["bench", "startup", "--runs", "0"]) == 2
    assert "--runs must be in [1, 100], got 0" in capsys.readouterr().err


def test_the_controllers_start_leaves_the_pid_the_scenario_and_unused_message_layouts_for_later(tmp_path):
    # GIVEN a fresh interpreter that builds what foldquad-fc builds before it connects in
    # ground-station mode (configuration, controller, ground station) WHEN it has started
    code = """
import sys
from firmware_model import fc_process
from foldquad_core.hil import stream
from foldquad.run.supervisor import find_free_instance

def stop_here(*args, **kwargs):   # where foldquad-fc would connect: everything is built
    raise SystemExit(0)

fc_process.connect_with_retry = stop_here
try:
    rc = fc_process.main(["--instance", str(find_free_instance()), "--gcs-config", sys.argv[1]])
    sys.exit(f"main returned {rc} before connecting")
except SystemExit as exc:
    if exc.code:
        raise
print(sorted(dict(stream._SPECS)), sorted(m for m in sys.modules if m.startswith(("firmware_model", "foldquad"))))
"""
    cfg = yaml.safe_load((REPO / "configs" / "gcs.yaml").read_text())
    cfg["links"]["gcs"]["remote_port_base"] = free_udp_port()   # not 14550 (a QGroundControl's)
    gcs_yaml = tmp_path / "gcs.yaml"
    gcs_yaml.write_text(yaml.safe_dump(cfg))
    out = subprocess.run([sys.executable, "-c", code, str(gcs_yaml)], capture_output=True, text=True,
                         timeout=60, cwd=REPO, env=dict(os.environ, PYTHONPATH=str(REPO)))
    assert out.returncode == 0, out.stderr
    specs, modules = out.stdout.strip().splitlines()[-1].split("] [")
    # THEN no message layout was built yet (the framer builds each on its first frame), and the
    # PID cascade (its tuning is part of the controller's: FQ_CTRL can switch to it) and the
    # scenario driver were not imported (the cascade flies; no --scenario)
    assert specs == "["
    later = {"firmware_model.control.pid.law", "firmware_model.control.pid.cascade",
             "firmware_model.mission.scenario_driver"}
    loaded = {m.strip("'") for m in modules.split(", ")}
    assert "firmware_model.control.pid.tuning" in loaded and not later & loaded
