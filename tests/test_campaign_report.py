"""The campaign report's paired comparison over any number of levels (foldquad/campaign/report.py),
on synthetic rows whose differences are known exactly."""

from __future__ import annotations

import math

import numpy as np
import pytest

from foldquad.campaign.report import paired_mode_stats, paired_stats


def _row(controller: str, seed: int, scenario: str, x: float, accepted: bool = True, status: str = "ok") -> dict:
    return {"status": status, "controller": controller, "seed": seed, "scenario": scenario, "model_mode": "switching",
            "pos_err_max_x_m": x, "accepted": accepted}


def _rows() -> list[dict]:
    rows = []
    # paper: 10 mm + seed; default: 2 mm less; pid: 5 mm more on the hover, 15 mm more on the square
    for seed in (1, 2, 3):
        for scen, pid_extra in (("hover", 0.005), ("square", 0.015)):
            base = 0.010 + 0.001 * seed + (0.02 if scen == "square" else 0.0)
            rows.append(_row("paper", seed, scen, base))
            rows.append(_row("default", seed, scen, base - 0.002 + 0.0001 * seed))
            rows.append(_row("pid", seed, scen, base + pid_extra, accepted=scen == "hover"))
    rows.append(_row("pid", 9, "hover", 0.5))                     # no partner: never paired
    rows.append(_row("paper", 4, "hover", math.nan, status="error"))
    return rows


def test_every_level_against_the_baseline_by_hand():
    st = paired_stats(_rows(), "controller", "paper")
    x = {(s["level"], s["scope"]): s for s in st if s["metric"] == "pos_err_max_x_m"}
    assert set(x) == {(lv, sc) for lv in ("default", "pid") for sc in ("all", "hover", "square")}
    assert x[("pid", "hover")]["pairs"] == 3 and x[("pid", "all")]["pairs"] == 6
    assert x[("pid", "hover")]["diff_mean"] == pytest.approx(0.005, abs=1e-12)
    assert x[("pid", "square")]["diff_mean"] == pytest.approx(0.015, abs=1e-12)
    assert x[("pid", "all")]["diff_mean"] == pytest.approx(0.010, abs=1e-12)
    # default − paper = −2 mm + 0.1 mm·seed: mean −1.8 mm, sd 0.1 mm over 3 pairs
    d = x[("default", "hover")]
    assert d["diff_mean"] == pytest.approx(-0.0018, abs=1e-12)
    t = 4.302652729911275                                        # Student t, 2 dof, 97.5 %
    assert d["ci_high"] - d["diff_mean"] == pytest.approx(t * 0.0001 / math.sqrt(3), rel=1e-9)
    assert x[("pid", "square")]["level_accepted"] == 0 and x[("pid", "square")]["baseline_accepted"] == 3
    assert x[("pid", "hover")]["baseline_mean"] == pytest.approx(0.012, abs=1e-12)


def test_baseline_defaults_to_the_first_level_and_one_level_gives_nothing():
    st = paired_stats(_rows(), "controller")
    assert {s["baseline"] for s in st} == {"default"}               # sorted: default < paper < pid
    assert paired_stats([r for r in _rows() if r["controller"] == "pid"], "controller") == []
    assert paired_stats(_rows(), "controller", "no_such") == []


def test_model_mode_wrapper_keeps_its_names():
    rows = [_row("paper", s, "hover", 0.01 * s) | {"model_mode": m, "pos_err_max_x_m": 0.01 * s + (0.003 if m == "lpv" else 0)}
            for s in (1, 2) for m in ("switching", "lpv")]
    x = next(s for s in paired_mode_stats(rows) if s["metric"] == "pos_err_max_x_m")
    assert x["pairs"] == 2 and x["diff_mean"] == pytest.approx(0.003, abs=1e-12)
    assert x["switching_mean"] == pytest.approx(0.015) and x["lpv_mean"] == pytest.approx(0.018)
    assert np.isfinite(x["ci_low"])


def test_report_of_a_controller_campaign_draws_the_paired_figure(tmp_path):
    from foldquad.campaign.report import write_report
    from foldquad.campaign.spec import load_campaign
    from foldquad_core.config import CONFIGS_DIR
    spec = load_campaign(CONFIGS_DIR / "campaigns" / "controllers.yaml")
    rows = []
    for i, run in enumerate(spec.runs):
        p = dict(run.params)
        x = 0.01 * (1 + p["seed"]) * {"paper": 1.0, "default": 1.0, "pid": 0.5}[p["controller"]]
        rows.append(p | {"run_index": i, "run_id": f"r{i}", "status": "ok", "pos_err_max_x_m": x,
                         "pos_err_max_z_m": 0.001, "bound_ratio": x / 0.04, "accepted": x < 0.04,
                         "acceptance_failures": "" if x < 0.04 else "x"})
    html = write_report(spec, rows, tmp_path).read_text()
    assert (tmp_path / "figures" / "paired_controllers.png").stat().st_size > 5000
    assert "figures/paired_controllers.png" in html and "pid - paper" in html and "default - paper" in html
