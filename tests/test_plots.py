"""Tests of `foldquad plot`: figures of a run folder, and clear errors on bad input.

The run folders are synthetic (written here to the run-logger contract): a 20 s hover
with a formation change every 5 s, and a 65 s square for the speed requirement.
"""

from __future__ import annotations

import json
import math
import os
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from foldquad.sim.closed_loop import COLUMNS
from foldquad_core.config import ConfigError
from foldquad.plots import (FIGURES, FormationBand, RunFileError, bands_from_column, load_run,
                            plot_run, robust_limits, yaw_for_display)

# one xdist worker for the whole module: its module fixtures are built once (make test: --dist loadgroup)
pytestmark = pytest.mark.xdist_group("plots")

#: The logger's column contract (foldquad/sim/closed_loop.py), which the figures read.
#: Arm angles (deg) and hover motor thrusts (N) per formation (NOTES.md table; T from the paper).
FORMATIONS = {
    "X": ((45, 45, 45, 45), (2.45, 2.45, 2.45, 2.45)),
    "H": ((0, 0, 0, 0), (2.45, 2.45, 2.45, 2.45)),
    "Y": ((45, 0, 0, 45), (2.2, 2.7, 2.7, 2.2)),
    "T": ((0, 90, 90, 0), (3.5, 1.4, 1.4, 3.5)),
}


def write_run(run_dir: Path, *, duration_s: float = 20.0, switch_every_s: float = 5.0,
              square_m: float = 0.0, seed: int = 1, summary: bool = True) -> Path:
    """Write a synthetic run folder: hover at 2 m (or a square of side square_m) at 100 Hz."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration_s, 0.01)
    n = t.size
    order = ["X", "H", "Y", "T"]
    idx = (t // switch_every_s).astype(int) % 4
    formation = np.array([order[i] for i in idx])
    if square_m > 0:  # corners every quarter of the run, linear legs
        corners = np.array([[0, 0], [square_m, 0], [square_m, square_m], [0, square_m], [0, 0]])
        s = t / duration_s * 4
        k = np.minimum(s.astype(int), 3)
        frac = (s - k)[:, None]
        ref_xy = corners[k] * (1 - frac) + corners[k + 1] * frac
    else:
        ref_xy = np.zeros((n, 2))
    ref_z = np.full(n, -2.0)
    # the true path lags the reference and wanders by ~1 cm
    lag = 30
    xy = np.vstack([np.repeat(ref_xy[:1], lag, axis=0), ref_xy[:-lag]]) \
        + np.cumsum(rng.normal(0, 5e-4, (n, 2)), axis=0) * 0.3
    z = ref_z + 0.01 * np.sin(0.7 * t) + 0.004 * rng.normal(size=n).cumsum() / math.sqrt(n)
    # transients of a few degrees after each switch, decaying in 0.5 s
    since = t % switch_every_s
    kick = np.where(t >= switch_every_s, np.exp(-since / 0.15), 0.0)
    roll = np.radians(1.5) * kick * np.sin(20 * since) + np.radians(0.1) * np.sin(0.9 * t)
    pitch = np.radians(-2.0) * kick * np.sin(15 * since) + np.radians(0.1) * np.cos(1.1 * t)
    yaw = np.radians(0.2) * np.sin(0.3 * t)
    ref_roll = roll + rng.normal(0, np.radians(0.3), n)
    roll[n // 3] = np.radians(40.0)  # one corrupted sample: must not set the y limits
    ref_pitch = pitch + rng.normal(0, np.radians(0.3), n)
    ref_yaw = np.zeros(n)
    tau = rng.normal(0, 0.004, (n, 3)) + 0.05 * kick[:, None] * np.array([1.0, -0.8, 0.1])
    arms = np.zeros((n, 4))
    motors = np.zeros((n, 4))
    prev = np.radians(FORMATIONS["X"][0])
    for i in range(n):  # servo rate limit 400 deg/s
        target = np.radians(FORMATIONS[formation[i]][0])
        prev = prev + np.clip(target - prev, -np.radians(4.0), np.radians(4.0))
        arms[i] = prev
        motors[i] = FORMATIONS[formation[i]][1]
    motors = motors + rng.normal(0, 0.03, (n, 4)) + 0.3 * kick[:, None]
    pos_us = np.where(np.arange(n) % 10 == 0, rng.uniform(300, 900, n), np.nan)
    data = {
        "t_s": t, "x_m": xy[:, 0], "y_m": xy[:, 1], "z_m": z,
        "vx_m_s": np.gradient(xy[:, 0], t), "vy_m_s": np.gradient(xy[:, 1], t),
        "vz_m_s": np.gradient(z, t), "roll_rad": roll, "pitch_rad": pitch, "yaw_rad": yaw,
        "p_rad_s": np.gradient(roll, t), "q_rad_s": np.gradient(pitch, t),
        "r_rad_s": np.gradient(yaw, t),
        "est_x_m": xy[:, 0] + rng.normal(0, 0.01, n), "est_y_m": xy[:, 1] + rng.normal(0, 0.01, n),
        "est_z_m": z + rng.normal(0, 0.01, n), "est_roll_rad": roll + rng.normal(0, 0.01, n),
        "est_pitch_rad": pitch + rng.normal(0, 0.01, n), "est_yaw_rad": yaw + rng.normal(0, 0.01, n),
        "ref_x_m": ref_xy[:, 0], "ref_y_m": ref_xy[:, 1], "ref_z_m": ref_z,
        "ref_vx_m_s": np.gradient(ref_xy[:, 0], t), "ref_vy_m_s": np.gradient(ref_xy[:, 1], t),
        "ref_vz_m_s": np.zeros(n), "ref_roll_rad": ref_roll, "ref_pitch_rad": ref_pitch,
        "ref_yaw_rad": ref_yaw, "thrust_cmd_n": motors.sum(axis=1),
        "torque_cmd_x_nm": tau[:, 0], "torque_cmd_y_nm": tau[:, 1], "torque_cmd_z_nm": tau[:, 2],
        **{f"motor_{i + 1}_n": motors[:, i] for i in range(4)},
        **{f"arm_{i + 1}_rad": arms[:, i] for i in range(4)},
        "att_solve_us": rng.uniform(15, 40, n), "pos_solve_us": pos_us,
    }
    run_dir.mkdir(parents=True, exist_ok=True)
    lines = [",".join(COLUMNS)]
    for i in range(n):
        lines.append(",".join(formation[i] if c == "formation" else repr(float(data[c][i]))
                              for c in COLUMNS))
    (run_dir / "timeseries.csv").write_text("\n".join(lines) + "\n")
    if summary:
        bands = []
        for k in range(int(math.ceil(duration_s / switch_every_s))):
            bands.append({"name": order[k % 4], "t_start_s": k * switch_every_s,
                          "t_end_s": min((k + 1) * switch_every_s, duration_s), "rms_error_m": 0.01})
        (run_dir / "summary.json").write_text(json.dumps(
            {"scenario": "square" if square_m else "hover", "mode": "switching",
             "formations": bands, "torque_limit_nm": 0.1}))
    return run_dir


def png_size(path: Path) -> tuple[int, int]:
    """Width and height of a PNG from its IHDR chunk."""
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n", f"{path.name} is not a PNG"
    return struct.unpack(">II", head[16:24])


@pytest.fixture(scope="module")
def hover_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Path]]:
    run_dir = write_run(tmp_path_factory.mktemp("hover"))
    return run_dir, plot_run(run_dir)


# ---------------------------------------------------------------------------
# figures
# ---------------------------------------------------------------------------
def test_every_figure_is_written_as_a_sensible_png(hover_run: tuple[Path, list[Path]]) -> None:
    # GIVEN a 20 s hover run folder WHEN plotted THEN every figure exists, in the folder
    run_dir, written = hover_run
    names = [p.name for p in written]
    assert names == [name for name, _ in FIGURES]
    assert {"path_top.png", "path_3d.png", "position.png", "motors.png", "torques.png",
            "attitude.png", "arms.png"} == set(names)
    for p in written:
        assert p.parent == run_dir and p.is_file()
        w, h = png_size(p)
        # figures are 8.5-10 in wide, 5-8.1 in high at 120 dpi (constrained layout keeps the size)
        assert 900 <= w <= 1300 and 500 <= h <= 1300, (p.name, w, h)
        # a drawn figure compresses to tens of kB; a blank canvas is ~5 kB
        assert p.stat().st_size > 20_000, (p.name, p.stat().st_size)


def test_figures_are_not_blank(hover_run: tuple[Path, list[Path]]) -> None:
    from matplotlib.image import imread

    _, written = hover_run
    for p in written:
        img = imread(p)[..., :3]
        non_white = np.mean(np.any(img < 0.95, axis=-1))
        # curves, bands, labels: at least 3 % of the pixels are not white
        assert non_white > 0.03, (p.name, non_white)


def test_plotting_is_headless_without_pyplot(tmp_path: Path) -> None:
    # GIVEN an interactive backend requested and no display WHEN plotting in a fresh
    # process THEN it still works, and pyplot (global figure state) is never imported
    run_dir = write_run(tmp_path / "r", duration_s=2.0, switch_every_s=1.0)
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env["MPLBACKEND"] = "TkAgg"
    code = ("import sys; from pathlib import Path; from foldquad.plots import plot_run; "
            f"print(len(plot_run(Path({str(run_dir)!r})))); "
            "print('matplotlib.pyplot' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == [str(len(FIGURES)), "False"]


def test_65_s_run_plots_fast(tmp_path: Path) -> None:
    # GIVEN the longest scenario (65 s square = 6500 rows) WHEN plotted THEN it takes < 10 s of
    # this process's CPU (~2.5 s measured alone). CPU, not wall time: on the shared 2-core machine
    # the wall time of the same plots was 12.5 and 15.8 s at load 6-10 (two CI runs failed on it)
    run_dir = write_run(tmp_path / "sq", duration_s=65.0, switch_every_s=15.0, square_m=4.0)
    t0 = time.process_time()
    written = plot_run(run_dir)
    cpu_s = time.process_time() - t0
    assert len(written) == len(FIGURES)
    assert cpu_s < 10.0, cpu_s


def test_bands_fall_back_to_the_formation_column(tmp_path: Path) -> None:
    # GIVEN no summary.json WHEN loading THEN bands come from the formation column
    run = load_run(write_run(tmp_path / "r", duration_s=4.0, switch_every_s=1.0, summary=False))
    assert [b.name for b in run.bands] == ["X", "H", "Y", "T"]
    # bands start at the first row of each formation (100 Hz rows: exact to one tick)
    assert [b.t_start_s for b in run.bands] == pytest.approx([0.0, 1.0, 2.0, 3.0], abs=0.011)
    assert run.scenario == "?" and run.torque_limit_nm == 0.1


def test_summary_bands_and_limit_are_used(tmp_path: Path) -> None:
    run_dir = write_run(tmp_path / "r", duration_s=4.0, switch_every_s=1.0)
    summary = json.loads((run_dir / "summary.json").read_text())
    summary["formations"] = [{"name": "LPV", "t_start_s": 0.0, "t_end_s": 4.0}]
    summary["torque_limit_nm"] = 0.05
    (run_dir / "summary.json").write_text(json.dumps(summary))
    run = load_run(run_dir)
    assert run.bands == (FormationBand("LPV", 0.0, 4.0),)
    assert run.torque_limit_nm == 0.05
    assert run.title == "hover · mode switching"


# ---------------------------------------------------------------------------
# pure helpers
# ---------------------------------------------------------------------------
def test_bands_from_column_runs() -> None:
    t = np.array([0.0, 0.1, 0.2, 0.3, 0.4])
    f = np.array(["X", "X", "H", "H", "X"])
    assert bands_from_column(t, f) == (FormationBand("X", 0.0, 0.2), FormationBand("H", 0.2, 0.4),
                                       FormationBand("X", 0.4, 0.4))


def test_robust_limits_drop_a_spike_keep_a_transient_and_the_lines() -> None:
    x = np.zeros(1000)
    x[500] = 100.0            # single corrupted sample
    x[200:210] = -3.0         # 10-sample transient (0.1 s at 100 Hz)
    lo, hi = robust_limits([x], keep=[np.array([2.0])], margin_frac=0.0)
    assert lo == pytest.approx(-3.0) and hi == pytest.approx(2.0)  # exact: no margin asked
    # reference kept even when far outside the data
    lo, hi = robust_limits([x], keep=[np.array([np.nan, 50.0])], margin_frac=0.1)
    assert hi == pytest.approx(50.0 + 0.1 * 53.0)
    # nothing finite: a defined, finite range
    lo, hi = robust_limits([np.full(5, np.nan)], min_span=2.0, margin_frac=0.0)
    assert (lo, hi) == (-1.0, 1.0)


def test_yaw_display_has_no_wrap_jump() -> None:
    # GIVEN a yaw crossing +-pi while tracking a reference crossing it too
    ref = np.linspace(3.0, 3.3, 50)
    ref_wrapped = np.angle(np.exp(1j * ref))
    yaw_wrapped = np.angle(np.exp(1j * (ref + 0.01)))
    yaw_d, ref_d = yaw_for_display(yaw_wrapped, ref_wrapped)
    # THEN both are continuous and 0.01 rad apart (float round-off only)
    assert np.max(np.abs(np.diff(ref_d))) < 0.01
    np.testing.assert_allclose(yaw_d - ref_d, 0.01, atol=1e-9)


# ---------------------------------------------------------------------------
# malformed input
# ---------------------------------------------------------------------------
def _csv(tmp_path: Path, text: str) -> Path:
    d = tmp_path / "bad"
    d.mkdir(exist_ok=True)
    (d / "timeseries.csv").write_text(text)
    return d


def test_missing_timeseries_names_the_file(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"timeseries\.csv.*file not found"):
        plot_run(tmp_path)
    with pytest.raises(ValueError, match="run folder not found"):
        plot_run(tmp_path / "nope")


def test_empty_and_header_only_files(tmp_path: Path) -> None:
    with pytest.raises(RunFileError, match="empty file"):
        plot_run(_csv(tmp_path, ""))
    with pytest.raises(RunFileError, match="at least two data rows"):
        plot_run(_csv(tmp_path, ",".join(COLUMNS) + "\n"))


def test_missing_columns_are_listed(tmp_path: Path) -> None:
    run_dir = write_run(tmp_path / "r", duration_s=0.5)
    text = (run_dir / "timeseries.csv").read_text().replace("motor_3_n", "motor_three")
    with pytest.raises(RunFileError, match=r"timeseries\.csv: header: missing required.*motor_3_n"):
        plot_run(_csv(tmp_path, text))


def test_bad_number_names_line_and_column(tmp_path: Path) -> None:
    run_dir = write_run(tmp_path / "r", duration_s=0.5)
    lines = (run_dir / "timeseries.csv").read_text().splitlines()
    cells = lines[3].split(",")
    cells[COLUMNS.index("z_m")] = "abc"
    lines[3] = ",".join(cells)
    with pytest.raises(RunFileError, match=r"line 4, column z_m: expected a number \(got 'abc'\)"):
        plot_run(_csv(tmp_path, "\n".join(lines)))


def test_truncated_row_and_time_going_back(tmp_path: Path) -> None:
    run_dir = write_run(tmp_path / "r", duration_s=0.5)
    lines = (run_dir / "timeseries.csv").read_text().splitlines()
    with pytest.raises(RunFileError, match=r"line 6: expected 43 fields"):
        plot_run(_csv(tmp_path, "\n".join(lines[:5] + [lines[5][:40]] + lines[6:])))
    swapped = lines[:4] + [lines[5], lines[4]] + lines[6:]
    with pytest.raises(RunFileError, match=r"line 6, column t_s: time must increase"):
        plot_run(_csv(tmp_path, "\n".join(swapped)))


def test_malformed_summary_names_the_key(tmp_path: Path) -> None:
    run_dir = write_run(tmp_path / "r", duration_s=0.5)
    (run_dir / "summary.json").write_text("{not json")
    with pytest.raises(RunFileError, match=r"summary\.json: <file>: invalid JSON"):
        plot_run(run_dir)
    (run_dir / "summary.json").write_text(json.dumps(
        {"formations": [{"name": "X", "t_start_s": 0.0, "t_end_s": 1.0},
                        {"name": "H", "t_start_s": 1.0}]}))
    with pytest.raises(ConfigError, match=r"formations\[1\]\.t_end_s: missing required key"):
        plot_run(run_dir)
    assert not list(run_dir.glob("*.png"))  # nothing written on bad input


def test_moving_mean_is_exact_on_a_ramp_and_keeps_the_ends() -> None:
    from foldquad.plots import moving_mean

    x = np.arange(10.0)
    m = moving_mean(x, 3)
    # interior: the mean of a linear ramp over a centred window is the ramp (round-off only)
    np.testing.assert_allclose(m[1:-1], x[1:-1], atol=1e-12)
    # ends: mean of the two available samples, no droop towards zero
    assert m[0] == pytest.approx(0.5) and m[-1] == pytest.approx(8.5)


def test_diverged_run_with_nan_and_lpv_only_still_plots(tmp_path: Path) -> None:
    # GIVEN a run whose state became nan after 1.5 s (a crashed sim), in LPV mode only,
    # without summary.json WHEN plotted THEN every figure is still written
    run_dir = write_run(tmp_path / "r", duration_s=2.0, switch_every_s=10.0, summary=False)
    lines = (run_dir / "timeseries.csv").read_text().splitlines()
    header = lines[0].split(",")
    out = [lines[0]]
    for k, line in enumerate(lines[1:]):
        cells = line.split(",")
        cells[header.index("formation")] = "LPV"
        if k >= 150:
            for name in ("x_m", "y_m", "z_m", "roll_rad", "torque_cmd_x_nm", "motor_1_n"):
                cells[header.index(name)] = "nan"
        out.append(",".join(cells))
    (run_dir / "timeseries.csv").write_text("\n".join(out) + "\n")
    run = load_run(run_dir)
    assert run.bands == (FormationBand("LPV", 0.0, pytest.approx(1.99)),)
    written = plot_run(run_dir)
    assert [p.name for p in written] == [name for name, _ in FIGURES]
    assert all(p.stat().st_size > 20_000 for p in written)
