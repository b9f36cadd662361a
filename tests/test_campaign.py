"""foldquad campaign: file validation, expansion, model mismatch, latency, Dask execution
(LocalCluster and a real scheduler + two workers on loopback), resume, error rows, Ctrl-C.

Kept short: smoke-sized campaigns of 2-20 s flights (each well under a second of CPU).
"""

from __future__ import annotations

import dataclasses
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml

from foldquad.campaign.build import build_run, wind_ned_m_s
from foldquad.campaign.executor import execute, open_client
from foldquad.campaign.mismatch import true_airframe
from foldquad.campaign.results import identity_columns, read_rows
from foldquad.campaign.spec import FACTORS, load_campaign
from foldquad.campaign.task import run_task
from foldquad.cli import main
from foldquad.sim.closed_loop import run_closed_loop
from foldquad_core.airframe import load_airframe
from foldquad_core.config import CONFIGS_DIR, ConfigError
from foldquad_core.scenario import load_scenario
from firmware_model.control.flight_controller import ControllerTuning

# one xdist worker for the whole module: its module fixtures are built once (make test: --dist loadgroup)
pytestmark = pytest.mark.xdist_group("campaign")

SMOKE = CONFIGS_DIR / "campaigns" / "smoke.yaml"
DASK = Path(sys.executable).with_name("dask")


def write_campaign(tmp_path: Path, data: dict | str, name: str = "c.yaml") -> Path:
    p = tmp_path / name
    p.write_text(data if isinstance(data, str) else yaml.safe_dump(data, sort_keys=False))
    return p


def identity(rows: list[dict]) -> list[dict]:
    cols = identity_columns(list(rows[0]))
    return [{c: r.get(c) for c in cols} for r in sorted(rows, key=lambda r: r["run_index"])]


# -- the campaign file ------------------------------------------------------------------
BAD_FILES = [
    ({"base": {"scenario": "hover"}, "grids": {}}, "grids", "unknown key"),
    ({"base": {"scenario": "hover"}, "grid": {"wind_sped_m_s": [1.0]}}, "grid.wind_sped_m_s", "unknown factor"),
    ({"base": {"scenario": "hover", "mass_error": 0.9}}, "base.mass_error", "must be <= 0.5"),
    ({"base": {"scenario": "hover", "cog_error_x_m": 0.05}}, "base.cog_error_x_m", "must be <= 0.03"),
    ({"runner": "mavlink", "base": {"scenario": "hover", "mass_error": 0.05}}, "base.mass_error",
     "not supported by the mavlink runner"),
    ({"runner": "sim", "base": {"scenario": "hover", "controller_slowdown": 2.0}}, "base.controller_slowdown",
     "not supported by the sim runner"),
    ({"base": {"seed": 1}}, "base", "missing required factor scenario"),
    ({"base": {"scenario": "no_such_scenario"}}, "base.scenario", "bad scenario"),
    ({"base": {"scenario": "hover", "seed": 1}, "grid": {"seed": [1, 2]}}, "grid.seed", "also set in base"),
    ({"base": {"scenario": "hover"}, "grid": {"seed": []}}, "grid.seed", "non-empty list"),
    ({"base": {"scenario": "hover"}, "grid": {"model_mode": ["switching", "mpc"]}}, "grid.model_mode[1]",
     "must be one of"),
    ({"base": {"scenario": "hover"}, "samples": {"count": 3, "seed": 1, "factors": {"seed": {"uniform": [0, 5]}}}},
     "samples.factors.seed.uniform", "need a float factor"),
    ({"base": {"scenario": "hover"}, "samples": {"count": 3, "seed": 1,
                                                 "factors": {"wind_speed_m_s": {"uniform": [2.0, 1.0]}}}},
     "samples.factors.wind_speed_m_s.uniform[1]", "must be >= low"),
    ({"base": {"scenario": "hover"}, "samples": {"count": 0, "seed": 1,
                                                 "factors": {"seed": {"integers": [0, 5]}}}},
     "samples.count", "must be >= 1"),
    ({"base": {"scenario": "hover", "change_times_s": [10.0, 5.0]}}, "base.change_times_s[1]", "must increase"),
    ({"base": {"scenario": "hover", "duration_s": 20.0, "change_times_s": [10.0, 30.0, 40.0]}}, "runs[0]",
     "must be <= 20"),
    ({"base": {"scenario": "hover", "formation_sequence": ["H", "Q", "T"]}}, "runs[0]", "unknown formation"),
    ({"base": {"scenario": "hover", "formation_sequence": ["T"]}}, "runs[0]", "formation_sequence has 1 entries"),
    ({"base": {"scenario": "hover"}, "grid": {"seed": [1, 1]}}, "grid", "same parameters"),
    ({"base": {"scenario": "hover"}, "timeout_s": 0}, "timeout_s", "must be > 0"),
    ({"base": {"scenario": "hover", "faults": [{"time_s": 5.0, "unit": "gyro", "type": "off"}]}},
     "base.faults[0].unit", "use runner: mavlink"),
    ({"base": {"scenario": "hover"}, "grid": {"faults": [[], [{"time_s": 5.0, "unit": "rotor", "type": "off"}]]}},
     "grid.faults[1][0].unit", "is not one of"),
    ({"base": {"scenario": "hover", "faults": [{"time_s": 5.0, "unit": "motor", "type": "stuck", "instance": 1}]}},
     "base.faults[0].type", "not simulated for SYSTEM_MOTOR"),
    ({"base": {"scenario": "hover", "faults": [{"time_s": 500.0, "unit": "motor", "type": "off"}]}},
     "runs[0]", "must be <= 65"),
]


@pytest.mark.parametrize("data,key,reason", BAD_FILES, ids=[b[1] + ":" + b[2][:12] for b in BAD_FILES])
def test_bad_campaign_file_names_the_key(tmp_path, capsys, data, key, reason):
    path = write_campaign(tmp_path, data)
    with pytest.raises(ConfigError) as exc:
        load_campaign(path)
    assert exc.value.key == key and reason in str(exc.value)
    # the command: one line on stderr naming file and key, exit 2, nothing run (no results folder)
    out = tmp_path / "out"
    assert main(["campaign", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and key in err[0] and str(path) in err[0]
    assert not out.exists()


def test_bad_options_and_missing_file(tmp_path, capsys):
    assert main(["campaign", str(SMOKE), "--workers", "0", "--out", str(tmp_path / "o")]) == 2
    assert "--workers" in capsys.readouterr().err
    assert main(["campaign", str(tmp_path / "nope.yaml")]) == 2
    assert "file not found" in capsys.readouterr().err


def test_every_factor_is_documented():
    doc = (Path(__file__).resolve().parent.parent / "docs" / "campaigns.md").read_text()
    for name in FACTORS:
        assert f"`{name}`" in doc, name


def test_grid_times_samples_expansion_and_seeded_draws(tmp_path):
    data = {"base": {"scenario": "hover", "duration_s": 10.0, "change_times_s": [2.0, 3.0, 4.0]},
            "grid": {"model_mode": ["switching", "lpv"], "wind_speed_m_s": [0.0, 1.0, 2.0]},
            "samples": {"count": 4, "seed": 5, "factors": {"seed": {"integers": [10, 20]},
                                                          "mass_error": {"uniform": [-0.1, 0.1]},
                                                          "ramp_profile": {"choice": ["linear", "smoothstep"]}}}}
    a = load_campaign(write_campaign(tmp_path, data))
    b = load_campaign(write_campaign(tmp_path, data, "same.yaml"))
    assert len(a.runs) == 2 * 3 * 4
    assert [r.params for r in a.runs] == [r.params for r in b.runs]      # same seed, same draws
    assert [r.run_id for r in a.runs] == [r.run_id for r in b.runs]      # id = parameters, not the file
    draws = [r.params for r in a.runs[:4]]
    assert all(10 <= d["seed"] <= 20 and -0.1 <= d["mass_error"] <= 0.1 for d in draws)
    # the same 4 samples at every grid point (paired comparisons need that)
    assert [(r.params["seed"], r.params["mass_error"]) for r in a.runs[4:8]] == [(d["seed"], d["mass_error"])
                                                                                  for d in draws]
    data["samples"]["seed"] = 6
    c = load_campaign(write_campaign(tmp_path, data, "other.yaml"))
    assert [r.params["mass_error"] for r in c.runs[:4]] != [d["mass_error"] for d in draws]
    assert a.varied == ("seed", "wind_speed_m_s", "mass_error", "ramp_profile", "model_mode")


def test_run_build_applies_every_factor(tmp_path):
    data = {"base": {"scenario": "hover", "duration_s": 30.0, "wind_speed_m_s": 2.0, "wind_direction_deg": 90.0,
                     "estimate_noise_scale": 3.0, "mass_error": 0.1, "inertia_error": -0.2,
                     "formation_sequence": ["H", "T"], "change_times_s": [10.0, 20.0], "ramp_time_s": 0.5,
                     "ramp_profile": "linear", "model_mode": "lpv", "controller_latency_ms": 20.0, "seed": 9}}
    spec = load_campaign(write_campaign(tmp_path, data))
    b = build_run(spec.runs[0].as_task(), "sim")
    base = load_scenario("hover", b.nominal_airframe.formation_names)
    assert b.scenario.duration_s == 30.0 and b.seed == 9
    np.testing.assert_allclose(b.scenario.wind_ned_m_s, (0.0, -2.0, 0.0), atol=1e-12)   # from the east
    assert b.scenario.estimate_noise.position_m == pytest.approx(3 * base.estimate_noise.position_m)
    assert [(c.time_s, c.formation) for c in b.scenario.formation_schedule] == [(10.0, "H"), (20.0, "T")]
    assert b.true_airframe.mass_kg == pytest.approx(1.1 * b.nominal_airframe.mass_kg, rel=1e-12)
    assert b.tuning.formation.transition_time_s == 0.5 and b.tuning.formation.ramp_profile == "linear"
    assert b.tuning.attitude.model_mode == "lpv" and b.controller_latency_ms == 20.0
    assert b.effective["wind_direction_deg"] == 90.0 and b.effective["formation_sequence"] == "H,T"
    assert b.effective["faults"] == ""
    data["base"]["faults"] = [{"time_s": 15.0, "unit": "servo", "type": "stuck", "instance": 2}]
    b = build_run(load_campaign(write_campaign(tmp_path, data, "f.yaml")).runs[0].as_task(), "sim")
    assert [(f.time_s, f.fault.describe()) for f in b.scenario.faults] == [(15.0, "servo 2 stuck")]
    assert b.effective["faults"] == "15s servo 2 stuck"
    # the default estimator: the onboard EKF on motion capture (issue 17)
    assert (b.scenario.estimator, b.effective["estimator"], b.scenario.aiding) == ("ekf", "ekf", "mocap")
    data["base"].update(estimator="ekf", aiding="gps")
    b = build_run(load_campaign(write_campaign(tmp_path, data, "e.yaml")).runs[0].as_task(), "sim")
    assert (b.scenario.estimator, b.scenario.aiding) == ("ekf", "gps")
    assert (b.effective["estimator"], b.effective["aiding"]) == ("ekf", "gps")


def test_wind_direction_is_where_it_blows_from():
    np.testing.assert_allclose(wind_ned_m_s(3.0, 0.0), (-3.0, 0.0, 0.0), atol=1e-12)    # from north: blows south
    np.testing.assert_allclose(wind_ned_m_s(3.0, 270.0), (0.0, 3.0, 0.0), atol=1e-12)   # from west: blows east


def test_true_airframe_mass_and_inertia_errors(airframe):
    t = true_airframe(airframe, 0.1, 0.2)
    assert t.mass_kg == pytest.approx(1.1 * airframe.mass_kg, rel=1e-12)
    for f, g in zip(airframe.formations, t.formations):
        np.testing.assert_allclose(g.inertia_table_kgm2, 1.2 * np.asarray(f.inertia_table_kgm2), rtol=1e-12)
    from foldquad_core.geometry import inertia_blended_kgm2
    # the plant's inertia at every formation is exactly (1 + e) x nominal
    for f in airframe.formations:
        th = np.asarray(f.arm_angles_rad)
        np.testing.assert_allclose(np.diag(inertia_blended_kgm2(th, t)), 1.2 * np.diag(
            inertia_blended_kgm2(th, airframe)), rtol=1e-9)
    assert true_airframe(airframe, 0.0, 0.0) is airframe
    with pytest.raises(ValueError, match="mass_error"):
        true_airframe(airframe, 0.7, 0.0)


def test_true_airframe_cog_error_moves_the_cog_at_every_formation(airframe):
    from foldquad_core.geometry import (GeometryConstants, cog_offset_m, geometry_snapshot_scalar,
                                        hover_thrusts_n, inertia_blended_kgm2)
    e = (0.01, -0.005, 0.002)
    t = true_airframe(airframe, 0.0, 0.0, e)
    assert t.mass_kg == pytest.approx(airframe.mass_kg, rel=1e-15)      # only the CoG moves
    k = GeometryConstants.from_airframe(t)
    for f in airframe.formations:
        th = np.asarray(f.arm_angles_rad)
        # the vehicle's CoG is e away from the nominal one (1e-12 m: one division by the mass)
        np.testing.assert_allclose(cog_offset_m(th, t) - cog_offset_m(th, airframe), e, atol=1e-12)
        # the plant's scalar fast path agrees with the reference functions for the shifted body
        cog, _, inertia = geometry_snapshot_scalar(th, k)
        np.testing.assert_allclose(cog, cog_offset_m(th, t), atol=1e-15)
        np.testing.assert_allclose(np.reshape(inertia, (3, 3)), inertia_blended_kgm2(th, t), atol=1e-15)
        # and the CAD inertia table stays what the plant flies at the formation (rtol 1e-9 as above)
        np.testing.assert_allclose(np.diag(inertia_blended_kgm2(th, t)), f.inertia_table_kgm2, rtol=1e-9)
    # a CoG 1 cm forward loads the front motors (1 front-right, 4 front-left) more than the rear ones
    x = np.asarray(airframe.formation("X").arm_angles_rad)
    fwd = hover_thrusts_n(x, true_airframe(airframe, 0.0, 0.0, (0.01, 0.0, 0.0)))
    nom = hover_thrusts_n(x, airframe)
    assert fwd[0] > nom[0] + 0.05 and fwd[3] > nom[3] + 0.05 and fwd[1] < nom[1] - 0.05
    assert float(np.sum(fwd)) == pytest.approx(float(np.sum(nom)), rel=1e-12)
    with pytest.raises(ValueError, match="cog_error_m"):
        true_airframe(airframe, 0.0, 0.0, (0.05, 0.0, 0.0))


def test_cog_error_factor_reaches_the_plant(tmp_path):
    data = {"base": {"scenario": "hover", "cog_error_x_m": 0.01}}
    b = build_run(load_campaign(write_campaign(tmp_path, data)).runs[0].as_task(), "sim")
    assert b.effective["cog_error_x_m"] == 0.01 and b.effective["cog_error_y_m"] == 0.0
    assert b.nominal_airframe.body_cog_offset_m == (0.0, 0.0, 0.0)      # the controller keeps the nominal
    assert b.true_airframe.body_cog_offset_m[0] == pytest.approx(
        0.01 * b.true_airframe.mass_kg / b.true_airframe.mass_body_kg, rel=1e-12)


def test_in_process_controller_latency_delays_commands_exactly(airframe):
    """Before lift-off the commands hardly depend on the plant (it sits on the ground), so with
    a fixed latency the motor thrusts of the first ticks are the undelayed ones shifted by
    latency / tick (5 ticks for 50 ms); 0 ms is the default loop bit for bit. On the truth: armed
    at t = 0 (on the EKF the first 0.65 s are spent disarmed, converging)."""
    scen = dataclasses.replace(load_scenario("hover", airframe.formation_names), duration_s=0.6, estimator="truth")
    tuning = ControllerTuning.load()
    ref = run_closed_loop(scen, airframe, tuning)
    zero = run_closed_loop(scen, airframe, tuning, controller_latency_ms=0.0)
    late = run_closed_loop(scen, airframe, tuning, controller_latency_ms=50.0)
    for c in ("motor_1_n", "z_m", "torque_cmd_x_nm"):
        np.testing.assert_array_equal(ref.column(c), zero.column(c))
    m_ref, m_late = ref.column("motor_1_n"), late.column("motor_1_n")
    lift = int(np.argmax(ref.column("z_m") < -1e-6))          # first tick off the ground
    assert lift > 10
    # 1 mN: on the ground the body still tilts a little under the (noise-driven) torque
    # commands, so the estimates of the two runs differ slightly; the thrust rises ~0.5 N per
    # tick here, so a shift of 4 or 6 ticks is off by far more than that
    np.testing.assert_allclose(m_late[5:lift], m_ref[:lift - 5], rtol=0, atol=1e-3)
    for wrong in (4, 6):
        assert np.max(np.abs(m_late[wrong:lift] - m_ref[:lift - wrong])) > 0.05
    assert np.all(m_late[:5] == 0.0) and m_ref[1] > 0.0


def test_in_process_faults_are_the_sitls_and_only_when_asked(airframe):
    """Motor 1 OFF at 6 s: with apply_faults its thrust decays with the motor lag (25 ms) to
    0 and stays there; without, the flight is the scenario's without faults, bit for bit."""
    from foldquad_core.faults import fault_from_names
    from foldquad_core.scenario import ScheduledFault
    base = dataclasses.replace(load_scenario("hover", airframe.formation_names), duration_s=7.0)
    faulty = dataclasses.replace(base, faults=(ScheduledFault(6.0, fault_from_names("motor", "off", 1)),))
    tuning = ControllerTuning.load()
    ref = run_closed_loop(base, airframe, tuning)
    ignored = run_closed_loop(faulty, airframe, tuning)
    hit = run_closed_loop(faulty, airframe, tuning, apply_faults=True)
    np.testing.assert_array_equal(ignored.column("motor_1_n"), ref.column("motor_1_n"))
    t, m1 = hit.column("t_s"), hit.column("motor_1_n")
    np.testing.assert_array_equal(m1[t < 6.0], ref.column("motor_1_n")[t < 6.0])
    assert ref.column("motor_1_n")[t > 6.2].min() > 2.0          # healthy: ~2.45 N in X hover
    # exp(-0.2 s / 25 ms) = 3e-4 of the ~2.45 N left 0.2 s after the failure
    assert np.all(m1[t > 6.2] < 2.45 * math.exp(-0.2 / 0.025) * 1.5)


# -- running ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def smoke_local(tmp_path_factory):
    """The smoke campaign on a LocalCluster of 2 workers (shared by the tests below)."""
    out = tmp_path_factory.mktemp("smoke_local")
    spec = load_campaign(SMOKE)
    with open_client(2) as client:
        outcome = execute(spec, out, client)
    return spec, out, outcome


def test_smoke_campaign_on_a_local_cluster(smoke_local):
    spec, out, outcome = smoke_local
    rows = read_rows(out / "results.parquet")
    assert len(rows) == len(spec.runs) == 8 and outcome.workers == 2 and outcome.failed == 0
    assert [r["run_index"] for r in rows] == list(range(8))
    assert all(r["status"] == "ok" and r["accepted"] for r in rows)
    # the paper's hover bounds hold in every smoke run (what the smoke file is for)
    assert max(r["pos_err_max_x_m"] for r in rows) < 0.04 and max(r["pos_err_max_z_m"] for r in rows) < 0.02
    # T segment: the paper's motor split (3.5 / 1.4 N, +-0.2 N as the scenario's acceptance)
    for r in rows:
        assert r["seg1_formation"] == "T" and abs(r["seg1_motor_1_n"] - 3.5) < 0.2 and abs(r["seg1_motor_2_n"] - 1.4) < 0.2
    # every parameter is a column, with its effective value
    assert {r["model_mode"] for r in rows} == {"switching", "lpv"} and {r["wind_speed_m_s"] for r in rows} == {0.0, 2.0}
    # the workers' rows are what the same run gives in this process (a row depends only on its parameters)
    mine = run_task(spec.runs[5].as_task(), spec.runner, 300.0)
    assert identity([mine]) == identity([rows[5]])


def test_report_of_the_smoke_campaign(smoke_local):
    from foldquad.campaign.report import paired_mode_stats, write_report
    spec, out, outcome = smoke_local
    html = write_report(spec, outcome.rows, out).read_text()
    assert "8/8 flown runs (100.0 %) keep" in html
    for png in ("acceptance.png", "paired_modes.png", "metric_pos_err_max_x_m.png", "metric_bound_ratio.png"):
        assert (out / "figures" / png).stat().st_size > 5000 and f"figures/{png}" in html
    stats = paired_mode_stats(outcome.rows)
    x = next(s for s in stats if s["metric"] == "pos_err_max_x_m")
    assert x["pairs"] == 4 and x["ci_low"] <= x["diff_mean"] <= x["ci_high"]
    by = {(r["seed"], r["wind_speed_m_s"], r["model_mode"]): r["pos_err_max_x_m"] for r in outcome.rows}
    diffs = [by[(s, w, "lpv")] - by[(s, w, "switching")] for s in (1, 2) for w in (0.0, 2.0)]
    assert x["diff_mean"] == pytest.approx(np.mean(diffs), abs=1e-12)


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_same_rows_through_a_real_scheduler_and_two_workers(smoke_local, tmp_path):
    """`dask scheduler` + 2 `dask worker` processes on loopback; the campaign through --scheduler."""
    spec, _, local = smoke_local
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    procs = []
    logs = []
    try:
        def start(args, name):
            log = (tmp_path / f"{name}.log").open("w")
            logs.append(log)
            procs.append(subprocess.Popen([str(DASK), *args], stdout=log, stderr=subprocess.STDOUT,
                                          start_new_session=True))

        start(["scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard",
               "--dashboard-address", "127.0.0.1:0"], "scheduler")
        for i in range(2):
            start(["worker", addr, "--host", "127.0.0.1", "--nthreads", "1", "--no-nanny", "--no-dashboard",
                   "--dashboard-address", "127.0.0.1:0", "--name", f"w{i}"], f"worker{i}")
        from distributed import Client
        deadline = time.monotonic() + 60
        while True:
            try:
                with Client(addr, timeout="5s") as c:
                    c.wait_for_workers(2, timeout=max(1.0, deadline - time.monotonic()))
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.5)
        out = tmp_path / "cluster"
        assert main(["campaign", str(SMOKE), "--scheduler", addr, "--out", str(out), "--no-report"]) == 0
        rows = read_rows(out / "results.parquet")
        assert identity(rows) == identity(local.rows)
        assert len({r["timing_worker"] for r in rows}) == 2      # both workers flew runs
    finally:
        # the workers first, the scheduler once they are gone: a worker told to stop after its
        # scheduler has left keeps trying to reach it and ignores SIGTERM until the SIGKILL 10 s
        # later (stopped all at once: 10-20 s lost in 4 of 5 runs of a script of this test's steps,
        # 1 of 6 of the test alone; in this order 0 of 9; issue 19)
        for group in (procs[1:], procs[:1]):
            for p in group:
                if p.poll() is None:
                    os.killpg(p.pid, signal.SIGTERM)
            for p in group:
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    os.killpg(p.pid, signal.SIGKILL)
                    p.wait(5)
        for log in logs:
            log.close()
    assert all(p.poll() is not None for p in procs)


def test_resume_skips_finished_runs_and_refuses_another_campaign(tmp_path, capsys, monkeypatch):
    data = {"name": "resume", "base": {"scenario": "hover", "duration_s": 10.0, "formation_sequence": ["H"],
                                             "change_times_s": [9.0]},
            "grid": {"seed": [1, 2, 3]}}
    path = write_campaign(tmp_path, data)
    out = tmp_path / "out"
    assert main(["campaign", str(path), "--out", str(out), "--workers", "1", "--no-report", "--keep-runs"]) == 0
    first = read_rows(out / "results.parquet")
    assert len(first) == 3
    # --keep-runs: each run's folder, its summary naming the run's parameters
    import json
    for r in first:
        folder = out / "runs" / f"{r['run_index']:04d}-{r['run_id']}"
        summary = json.loads((folder / "summary.json").read_text())
        assert summary["campaign_parameters"]["seed"] == r["seed"] == summary["seed"]
        assert summary["position_error_max_m"]["x"] == r["pos_err_max_x_m"]
        assert (folder / "timeseries.csv").stat().st_size > 10_000
    # drop run 1 as if the campaign had been stopped before it finished
    table = pq.read_table(out / "results.parquet")
    pq.write_table(table.take([0, 2]), out / "results.parquet")
    # without --resume an existing results file is not overwritten
    assert main(["campaign", str(path), "--out", str(out), "--workers", "1"]) == 2
    assert "--resume" in capsys.readouterr().err
    assert main(["campaign", str(path), "--out", str(out), "--workers", "1", "--resume", "--no-report"]) == 0
    printed = capsys.readouterr().out
    assert "(1 new in" in printed and "2 kept from before" in printed
    again = read_rows(out / "results.parquet")
    assert len(again) == 3
    assert again[0] == first[0] and again[2] == first[2]       # kept as they were, timing columns included
    assert identity([again[1]]) == identity([first[1]])         # the re-flown run gives the same row
    # with nothing left to fly, --resume finishes without starting a cluster (it took 7 s)
    import foldquad.campaign.executor as executor

    def no_cluster(*_a, **_k):
        raise AssertionError("a cluster was started with nothing to fly")
    monkeypatch.setattr(executor, "open_client", no_cluster)
    assert main(["campaign", str(path), "--out", str(out), "--resume", "--no-report"]) == 0
    printed = capsys.readouterr().out
    assert "nothing left to fly, no cluster started" in printed and "(0 new in" in printed
    assert "3 kept from before" in printed and read_rows(out / "results.parquet") == again
    monkeypatch.undo()
    other = write_campaign(tmp_path, {**data, "grid": {"seed": [7]}}, "other.yaml")
    assert main(["campaign", str(other), "--out", str(out), "--resume"]) == 2
    assert "not runs of campaign" in capsys.readouterr().err


def test_a_run_over_its_time_limit_is_an_error_row_and_the_campaign_goes_on(tmp_path, capsys):
    # 3000 s of flight cannot finish in 5 s of wall time; 10 s of flight takes ~0.5 s (x21 real
    # time in process when the machine is quiet, default on the EKF; the limit, which counts the
    # flight's wall time only (sim wall_timeout_s), leaves room for x10 slower under load). It was
    # 15 s, 18 s of the suite waiting for the timeout (issue 19)
    data = {"timeout_s": 5.0, "base": {"scenario": "hover", "formation_sequence": ["H"], "change_times_s": [9.0]},
            "grid": {"duration_s": [10.0, 3000.0, 11.0]}}
    out = tmp_path / "out"
    assert main(["campaign", str(write_campaign(tmp_path, data)), "--out", str(out), "--workers", "1"]) == 1
    rows = read_rows(out / "results.parquet")
    assert [r["status"] for r in rows] == ["ok", "error", "ok"]
    assert rows[1]["error"].startswith("timed out: run stopped after 5 s") and rows[1]["pos_err_max_x_m"] is None
    assert rows[1]["duration_s"] == 3000.0                     # the parameters are in the error row too
    assert "timed out" in capsys.readouterr().err
    html = (out / "report.html").read_text()
    assert "Error rows" in html and "2/2 flown runs" in html


def test_ctrl_c_stops_cleanly_and_keeps_finished_runs(tmp_path):
    data = {"name": "interrupt", "base": {"scenario": "hover", "duration_s": 12.0,
                                                     "formation_sequence": ["T"], "change_times_s": [10.0]}, "grid": {"seed": list(range(40))}}
    path = write_campaign(tmp_path, data)
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "foldquad.cli", "campaign", str(path), "--out", str(out),
                             "--workers", "1", "--no-report"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 90
        while not (out / "results.parquet").exists() and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.2)
        assert (out / "results.parquet").exists()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)
    assert proc.returncode == 130, err
    assert "interrupted" in err
    rows = read_rows(out / "results.parquet")
    assert 1 <= len(rows) < 40 and all(r["status"] == "ok" for r in rows)
    # and --resume flies exactly the rest (checked on the counts, not re-run here: see the resume test)


@pytest.mark.mavlink
def test_mavlink_runner_gives_the_in_process_rows(tmp_path):
    """runner: mavlink (foldquad-sitl + foldquad-fc per run, each on a free instance) against
    runner: sim, paper and default, with and without a 20 ms controller latency (SITL --latency-ms
    vs the in-process emulation; both runners tell the controller)."""
    base = {"timeout_s": 120.0, "base": {"scenario": "hover", "duration_s": 12.0, "formation_sequence": ["T"],
                                         "change_times_s": [10.0]},
            "grid": {"controller": ["paper", "default"], "controller_latency_ms": [0.0, 20.0]}}
    rows = {}
    for runner in ("sim", "mavlink"):
        path = write_campaign(tmp_path, {**base, "runner": runner}, f"{runner}.yaml")
        out = tmp_path / runner
        assert main(["campaign", str(path), "--out", str(out), "--workers", "1", "--no-report"]) == 0
        rows[runner] = read_rows(out / "results.parquet")
    for s, m in zip(rows["sim"], rows["mavlink"]):
        assert s["status"] == m["status"] == "ok" and m["runner"] == "mavlink"
        assert m["timing_deadline_misses"] is not None      # the processes' own timing is in the row
        for c in identity_columns(list(s)):
            if c in ("run_id", "runner"):
                continue
            if isinstance(s[c], float):
                # the HIL link carries float32: the two loops agree to its rounding (the summary
                # keeps 6 decimals), 1e-5 in metres / N m / N is far below any bound
                assert m[c] == pytest.approx(s[c], abs=1e-5), c
            else:
                assert m[c] == s[c], c
    by = {(r["controller"], r["controller_latency_ms"]): r for r in rows["sim"]}
    # the latency matters: 20 ms costs the paper's cascade > 10 mN m of roll torque; default, told
    # the latency by both runners (MPC_DELAY_MS), predicts over it and pays less (measured 4 mN m)
    assert by[("paper", 20.0)]["torque_max_x_nm"] > by[("paper", 0.0)]["torque_max_x_nm"] + 0.01
    assert (by[("default", 20.0)]["torque_max_x_nm"] - by[("default", 0.0)]["torque_max_x_nm"]
            < by[("paper", 20.0)]["torque_max_x_nm"] - by[("paper", 0.0)]["torque_max_x_nm"])


def test_a_run_whose_worker_dies_twice_is_an_error_row_and_the_rest_fly(tmp_path):
    """SIGKILL to the LocalCluster worker while it flies a long run, twice (the run is flown
    once more after the first death): that run is an error row (KilledWorker), the nanny
    restarts the worker each time, and the other runs -- queued, not on the dying worker --
    fly."""
    import threading
    data = {"timeout_s": 100.0, "base": {"scenario": "hover", "formation_sequence": ["H"], "change_times_s": [9.0]},
            "grid": {"duration_s": [3000.0, 10.0, 11.0]}}
    spec = load_campaign(write_campaign(tmp_path, data))
    long_key = f"foldquad-run-{spec.runs[0].run_id}"
    killed: list[int] = []
    with open_client(1) as client:

        def kill_twice():
            # 1 s after the long run is processing it is flying (3000 s of flight take more
            # than a minute of wall time); each kill hits a fresh (restarted) worker
            deadline = time.monotonic() + 120
            while len(killed) < 2 and time.monotonic() < deadline:
                time.sleep(0.2)
                try:
                    where = [w for w, keys in client.processing().items() if long_key in keys]
                    if not where:
                        continue
                    time.sleep(1.0)
                    pid = client.run(os.getpid, workers=where)[where[0]]
                except Exception:   # the worker is still going away / coming back
                    continue
                if pid not in killed:
                    os.kill(pid, signal.SIGKILL)
                    killed.append(pid)

        killer = threading.Thread(target=kill_twice, daemon=True)
        killer.start()
        outcome = execute(spec, tmp_path / "out", client)
        killer.join(10)
    rows = outcome.rows
    assert len(killed) == 2
    assert [r["status"] for r in rows] == ["error", "ok", "ok"]
    assert rows[0]["error"].startswith("KilledWorker: its worker died while running it")
    assert rows[0]["duration_s"] == 3000.0 and outcome.failed == 1
    assert rows[1]["timing_worker"] not in {f"{socket.gethostname()}:{p}" for p in killed}


def test_bench_campaign_short_version(tmp_path):
    """`foldquad bench campaign` on 4 short runs: both passes, the same table, figures that add up."""
    from foldquad.bench.campaign import bench_campaign
    data = {"name": "bench-short", "base": {"scenario": "hover", "duration_s": 10.0, "formation_sequence": ["H"],
                                            "change_times_s": [9.0]}, "grid": {"seed": [1, 2, 3, 4]}}
    r = bench_campaign(write_campaign(tmp_path, data))
    one, two = r["one_worker"], r["two_workers"]
    assert r["runs"] == 4 and one["workers"] == 1 and two["workers"] == 2 and r["identical_tables"]
    assert r["speedup"] == pytest.approx(one["wall_s"] / two["wall_s"], rel=1e-2)   # both rounded to 1 ms
    assert r["overhead_per_run_s"] == pytest.approx((one["wall_s"] - one["task_s_sum"]) / 4, abs=1e-3)
    assert 0.0 < one["task_cpu_share"] <= 1.05      # CPU / wall of a single-threaded run (5 %: clock granularity)
    assert set(r) >= {"speedup", "overhead_pct_of_run", "targets"}


def test_the_expected_motor_thrusts_scale_with_the_true_weight():
    """A campaign's mass error: the hover's T-formation figures (3.5 / 1.4 N, the paper's, for the
    nominal 1 kg vehicle) are expected × (1 + e), since the motors of a heavier vehicle must carry its
    weight whatever flies it; the position and torque bounds do not move."""
    from foldquad.sim.closed_loop import check_acceptance

    sc = load_scenario("hover", load_airframe().formation_names)
    # a +10 % hover that keeps every position and torque bound; its T motors carry 1.1 × the split
    summary = {"position_error_max_m": {"x": 0.012, "y": 0.006, "z": 0.012},
               "torque_cmd_max_abs_nm": [0.09, 0.09, 0.03],
               "formations": [{"name": "T", "motor_thrust_mean_n": [3.85, 1.54, 1.54, 3.85]}],
               "mission": {"items_reached": 1, "items_total": 1}, "constraint_violations": 0, "errors": []}
    nominal = check_acceptance(summary, sc)
    # against the nominal split: motors 1 and 4 are 0.35 N over (tolerance 0.2 N), 2 and 3 0.14 N (within)
    assert [f.split(" mean")[0] for f in nominal] == ["formation T motor 1", "formation T motor 4"]
    assert check_acceptance(summary, sc, weight_ratio=1.1) == []
    # told 10 % lighter, the heavier vehicle's thrusts fail on every motor: 3.85 against 3.15 N,
    # 1.54 against 1.26 N (0.28 N > 0.2)
    assert len(check_acceptance(summary, sc, weight_ratio=0.9)) == 4
    # a position bound still fails whatever the weight
    summary["position_error_max_m"]["z"] = 0.44
    assert check_acceptance(summary, sc, weight_ratio=1.1) == ["position error max z = 0.44 m (bound < 0.02 m)"]
    for bad in (0.0, -1.0, math.nan):
        with pytest.raises(ValueError, match="weight_ratio"):
            check_acceptance(summary, sc, weight_ratio=bad)
