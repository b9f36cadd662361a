"""Figures of a run folder, as the paper shows them (``foldquad plot DIR``).

A run folder holds ``timeseries.csv`` (one row per 100 Hz control tick, columns named
with their unit, world NED / body FRD) and optionally ``summary.json`` (``scenario``,
``mode``, ``formations`` = list of ``{"name", "t_start_s", "t_end_s"}``,
``torque_limit_nm``). :func:`plot_run` writes into the same folder:

``path_top.png``   top view, east y to the right, north x up, equal aspect, the path
                   coloured by formation with the formation changes marked
``path_3d.png``    3-D path against the reference with altitude (−z) up
``position.png``   north x, east y and altitude −z against time, reference dashed
``attitude.png``   roll, pitch, yaw (deg) of the true state against the attitude reference
``torques.png``    torque commands τx, τy, τz (N·m) with the ±limit constraint lines
``motors.png``     the four motor thrusts (N)
``arms.png``       the four arm (servo) angles (deg)

Every time plot shades the formations as background bands named in the band. Frames
are converted only here, at the edge: altitude is −z, and the 3-D plot is drawn in
east-north-up so that it is a right-handed picture.

Figures are drawn on :class:`matplotlib.figure.Figure` objects rendered by the Agg
canvas, never through :mod:`matplotlib.pyplot`: that is headless whatever backend the
environment selects (no display needed, ``MPLBACKEND`` ignored) and leaves no global
figure state behind in a caller's process.

A missing or malformed input raises :class:`RunFileError` — a
:class:`~foldquad_core.config.ConfigError`, hence a :class:`ValueError` — naming the file,
the column, line or key, and the bad value, so the CLI prints it in one line.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from foldquad_core.config import ConfigError, Section

if TYPE_CHECKING:  # matplotlib is imported lazily: `foldquad --help` must stay fast
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

TIMESERIES_FILE = "timeseries.csv"
SUMMARY_FILE = "summary.json"
#: Torque-command bound drawn when summary.json has no ``torque_limit_nm`` (paper |u| ≤ 0.1).
DEFAULT_TORQUE_LIMIT_NM = 0.1
DPI = 120
#: Window of the moving mean drawn over the (noisy) torque commands, s.
MEAN_WINDOW_S = 0.25

#: Numeric columns the figures need; other columns of the contract (estimates, rates,
#: velocities, solve times) are read when present but not required.
REQUIRED_COLUMNS = (
    "t_s", "x_m", "y_m", "z_m", "roll_rad", "pitch_rad", "yaw_rad",
    "ref_x_m", "ref_y_m", "ref_z_m", "ref_roll_rad", "ref_pitch_rad", "ref_yaw_rad",
    "torque_cmd_x_nm", "torque_cmd_y_nm", "torque_cmd_z_nm",
    "motor_1_n", "motor_2_n", "motor_3_n", "motor_4_n",
    "arm_1_rad", "arm_2_rad", "arm_3_rad", "arm_4_rad",
)
FORMATION_COLUMN = "formation"
#: Columns kept as text.
TEXT_COLUMNS = (FORMATION_COLUMN,)

#: Motor/arm positions (geometry.py table: 1,4 front; 1,2 right).
MOTOR_POSITIONS = ("front-right", "rear-right", "rear-left", "front-left")

#: Fixed colour per known formation so that X is the same colour in every figure and run.
_FORMATION_COLOURS = {
    "X": "tab:blue", "H": "tab:orange", "Y": "tab:green", "T": "tab:red", "LPV": "tab:purple",
}
_SPARE_COLOURS = ("tab:brown", "tab:pink", "tab:olive", "tab:cyan", "tab:gray")
_BAND_ALPHA = 0.13
#: Fraction of the y range kept free above the data for the band names.
_LABEL_HEADROOM = 0.16


class RunFileError(ConfigError):
    """A run-folder file (timeseries.csv, summary.json) is missing or malformed.

    A :class:`~foldquad_core.config.ConfigError` (so a :class:`ValueError`): ``file`` is the
    path, ``key`` the column / line / JSON key, ``value`` the offending value.
    """


@dataclass(frozen=True)
class FormationBand:
    """One time interval flown in one formation.

    Attributes
    ----------
    name : str
        Formation name (X, H, Y, T, LPV, ...).
    t_start_s, t_end_s : float
        Interval, s, ``t_start_s <= t_end_s``.
    """

    name: str
    t_start_s: float
    t_end_s: float


@dataclass(frozen=True)
class RunData:
    """A run folder's contents, validated.

    Attributes
    ----------
    run_dir : Path
        The folder.
    columns : dict[str, numpy.ndarray]
        Every numeric column of timeseries.csv, each shape (N,), float, unit in the name.
    formation : numpy.ndarray
        The ``formation`` column, shape (N,), str.
    scenario, mode : str
        From summary.json (``"?"`` when absent).
    model_mode : str
        summary.json ``model_mode`` (attitude-MPC model: switching, lpv), ``""`` if absent.
    bands : tuple[FormationBand, ...]
        Formation intervals: summary.json ``formations`` if given, else runs of equal
        values of the ``formation`` column.
    torque_limit_nm : float
        Torque-command bound drawn on torques.png, N·m.
    """

    run_dir: Path
    columns: dict[str, np.ndarray]
    formation: np.ndarray
    scenario: str
    mode: str
    bands: tuple[FormationBand, ...]
    torque_limit_nm: float
    model_mode: str = ""
    #: "" for a complete run; else the summary's ``reason`` (a partial run: a process died).
    partial: str = ""

    @property
    def t_s(self) -> np.ndarray:
        """Time of each row, s, shape (N,)."""
        return self.columns["t_s"]

    @property
    def title(self) -> str:
        """Run name for figure titles."""
        model = f" · {self.model_mode} model" if self.model_mode else ""
        partial = f" · PARTIAL (to t = {self.t_s[-1]:.1f} s)" if self.partial else ""
        return f"{self.scenario} · mode {self.mode}{model}{partial}"


# ---------------------------------------------------------------------------
# reading
# ---------------------------------------------------------------------------
def read_timeseries(path: Path) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Read and validate a run's timeseries.csv.

    Parameters
    ----------
    path : Path
        The CSV file: header row, then one row per control tick.

    Returns
    -------
    columns : dict[str, numpy.ndarray]
        Numeric columns, each shape (N,), float (``nan`` allowed except in ``t_s``).
    formation : numpy.ndarray
        Formation column, shape (N,), str.

    Raises
    ------
    RunFileError
        File missing or empty, required columns missing, a row of the wrong length, a
        non-numeric value, fewer than two rows, or ``t_s`` not finite and increasing.
    """
    f = str(path)
    if not path.is_file():
        raise RunFileError(f, "<file>", f, "file not found (is this a run folder?)")
    try:
        with path.open(newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise RunFileError(f, "<file>", None, f"cannot read as CSV: {exc}") from None
    if not rows:
        raise RunFileError(f, "<file>", None, "empty file (no header row)")
    header = [h.strip() for h in rows[0]]
    missing = [c for c in (*REQUIRED_COLUMNS, FORMATION_COLUMN) if c not in header]
    if missing:
        raise RunFileError(f, "header", ", ".join(missing),
                           f"missing required column(s) (header has {len(header)} columns)")
    dup = sorted({h for h in header if header.count(h) > 1})
    if dup:
        raise RunFileError(f, "header", ", ".join(dup), "duplicate column name(s)")
    body = rows[1:]
    # a trailing blank line is harmless; any other short row is a truncated write
    while body and not any(cell.strip() for cell in body[-1]):
        body.pop()
    if len(body) < 2:
        raise RunFileError(f, "<rows>", len(body), "need at least two data rows to plot")
    width = len(header)
    for i, row in enumerate(body):
        if len(row) != width:
            raise RunFileError(f, f"line {i + 2}", len(row),
                               f"expected {width} fields like the header")
    table = np.array(body, dtype=object)
    columns: dict[str, np.ndarray] = {}
    formation = np.char.strip(table[:, header.index(FORMATION_COLUMN)].astype(str))
    for j, name in enumerate(header):
        if name in TEXT_COLUMNS:
            continue
        raw = table[:, j].astype(str)
        try:
            columns[name] = raw.astype(float)
        except ValueError:
            for i, cell in enumerate(raw):  # only on failure: find the cell to name it
                try:
                    float(cell)
                except ValueError:
                    raise RunFileError(f, f"line {i + 2}, column {name}", str(cell),
                                       "expected a number") from None
            raise  # pragma: no cover - astype failed but every cell parses
    t = columns["t_s"]
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        raise RunFileError(f, f"line {bad[0] + 2}, column t_s", float(t[bad[0]]), "time must be finite")
    back = np.flatnonzero(np.diff(t) <= 0.0)
    if back.size:
        raise RunFileError(f, f"line {back[0] + 3}, column t_s", float(t[back[0] + 1]),
                           f"time must increase (previous row {float(t[back[0]])!r})")
    return columns, formation


def read_summary(path: Path) -> Section | None:
    """Parse summary.json into a :class:`~foldquad_core.config.Section`, or ``None`` if absent.

    Raises
    ------
    RunFileError
        Invalid JSON, or not a JSON object.
    """
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RunFileError(str(path), "<file>", None, f"invalid JSON: {exc}") from None
    if not isinstance(data, dict):
        raise RunFileError(str(path), "<root>", type(data).__name__, "expected a JSON object")
    return Section(data, str(path))


def bands_from_summary(summary: Section) -> tuple[FormationBand, ...]:
    """Formation intervals from summary.json ``formations`` (empty if the key is absent).

    Raises
    ------
    ConfigError
        An entry without a string ``name`` or numeric ``t_start_s``/``t_end_s``, or
        ending before it starts; the error names the entry, e.g. ``formations[2].t_end_s``.
    """
    raw = summary.raw("formations", [])
    if not isinstance(raw, list):
        raise summary.error("formations", raw, "expected a list of {name, t_start_s, t_end_s}")
    bands = []
    for i, item in enumerate(raw):
        sec = Section(item, summary.file, summary.key(f"formations[{i}]"))
        start = sec.float("t_start_s")
        end = sec.float("t_end_s", min=start)
        bands.append(FormationBand(sec.str("name"), start, end))
    return tuple(bands)


def bands_from_column(t_s: np.ndarray, formation: np.ndarray) -> tuple[FormationBand, ...]:
    """Formation intervals from runs of equal values in the ``formation`` column.

    Parameters
    ----------
    t_s : numpy.ndarray
        Row times, s, shape (N,), increasing.
    formation : numpy.ndarray
        Formation per row, shape (N,), str.

    Returns
    -------
    tuple[FormationBand, ...]
        One band per run; a band lasts until the first row of the next band, the last
        until the last row.
    """
    if len(t_s) == 0:
        return ()
    change = np.flatnonzero(formation[1:] != formation[:-1]) + 1
    starts = np.concatenate(([0], change))
    ends_t = np.concatenate((t_s[change], [t_s[-1]]))
    return tuple(FormationBand(str(formation[s]), float(t_s[s]), float(e))
                 for s, e in zip(starts, ends_t))


def load_run(run_dir: Path) -> RunData:
    """Read and validate a run folder (timeseries.csv required, summary.json optional).

    Raises
    ------
    RunFileError, ConfigError
        Missing or malformed files; the message names file, key and value.
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise RunFileError(str(run_dir), "<folder>", str(run_dir), "run folder not found")
    columns, formation = read_timeseries(run_dir / TIMESERIES_FILE)
    summary = read_summary(run_dir / SUMMARY_FILE)
    scenario, mode, model_mode, bands, limit = "?", "?", "", (), DEFAULT_TORQUE_LIMIT_NM
    partial = ""
    if summary is not None:
        if summary.raw("complete", True) is False:
            partial = str(summary.raw("reason", None) or "incomplete run")
        scenario = str(summary.raw("scenario", "?"))
        mode = str(summary.raw("mode", "?"))
        model_mode = str(summary.raw("model_mode", None) or "")
        bands = bands_from_summary(summary)
        limit = summary.float("torque_limit_nm", DEFAULT_TORQUE_LIMIT_NM, min=0.0, min_exclusive=True)
    if not bands:
        bands = bands_from_column(columns["t_s"], formation)
    return RunData(run_dir, columns, formation, scenario, mode, bands, limit, model_mode, partial)


# ---------------------------------------------------------------------------
# pure helpers
# ---------------------------------------------------------------------------
def robust_limits(
    samples: Iterable[np.ndarray],
    keep: Iterable[np.ndarray | float] = (),
    *,
    percentiles: tuple[float, float] = (0.5, 99.5),
    median_window: int = 5,
    margin_frac: float = 0.08,
    min_span: float = 1e-6,
) -> tuple[float, float]:
    """Y limits that ignore isolated outliers but keep transients and given lines.

    The data range is the union of (a) the ``percentiles`` of all finite samples —
    this keeps most of a noise band — and (b) the min/max of a running median over
    ``median_window`` samples — this keeps any excursion lasting at least half the
    window (a formation-switch transient) while dropping single-sample spikes. The
    finite values of ``keep`` (references, constraint lines) are always inside.

    Parameters
    ----------
    samples : iterable of numpy.ndarray
        Curves whose outliers may be cut, each shape (N_k,).
    keep : iterable of numpy.ndarray or float
        Values that must stay visible.
    percentiles : (float, float)
        Lower/upper percentile, in percent.
    median_window : int
        Running-median window, samples.
    margin_frac : float
        Margin added on each side, fraction of the span.
    min_span : float
        Smallest span (same unit as the data); a flat curve gets this span centred on it.

    Returns
    -------
    (float, float)
        ``(low, high)``, finite, ``high > low``.
    """
    lo, hi = math.inf, -math.inf
    for s in samples:
        x = np.asarray(s, dtype=float)
        x = x[np.isfinite(x)]
        if x.size == 0:
            continue
        p_lo, p_hi = np.percentile(x, percentiles)
        lo, hi = min(lo, p_lo), max(hi, p_hi)
        if x.size >= median_window:
            med = np.median(np.lib.stride_tricks.sliding_window_view(x, median_window), axis=1)
            lo, hi = min(lo, float(med.min())), max(hi, float(med.max()))
    for k in keep:
        x = np.atleast_1d(np.asarray(k, dtype=float))
        x = x[np.isfinite(x)]
        if x.size:
            lo, hi = min(lo, float(x.min())), max(hi, float(x.max()))
    if not math.isfinite(lo):
        lo, hi = -0.5 * min_span, 0.5 * min_span  # nothing finite to show
    if hi - lo < min_span:
        mid = 0.5 * (lo + hi)
        lo, hi = mid - 0.5 * min_span, mid + 0.5 * min_span
    pad = margin_frac * (hi - lo)
    return float(lo - pad), float(hi + pad)


def yaw_for_display(yaw_rad: np.ndarray, ref_yaw_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Yaw and yaw reference without ±π jumps, and never 2π apart from each other.

    The reference is unwrapped; the yaw is drawn as reference + wrapped error, so a
    wrap of either angle does not show as a 360° spike.

    Parameters
    ----------
    yaw_rad, ref_yaw_rad : numpy.ndarray
        Angles, rad, shape (N,); ``nan`` allowed.

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        ``(yaw, ref_yaw)``, rad, shape (N,).
    """
    ref = np.asarray(ref_yaw_rad, dtype=float).copy()
    ok = np.isfinite(ref)
    ref[ok] = np.unwrap(ref[ok])
    err = np.angle(np.exp(1j * (np.asarray(yaw_rad, dtype=float) - ref)))
    return ref + err, ref


def moving_mean(x: np.ndarray, window: int) -> np.ndarray:
    """Centred moving mean over ``window`` samples, same shape as ``x`` (N,).

    The ends use the samples available (shorter window), so there is no edge droop;
    a ``nan`` sample makes the windows containing it ``nan`` (a gap, not a fake value).
    """
    x = np.asarray(x, dtype=float)
    if window <= 1 or x.size == 0:
        return x.copy()
    kernel = np.ones(window)
    total = np.convolve(x, kernel, mode="same")
    count = np.convolve(np.ones_like(x), kernel, mode="same")
    return total / count


def formation_colour(name: str, names_in_order: Sequence[str]) -> str:
    """Colour of a formation: fixed for X/H/Y/T/LPV, else a spare colour by order."""
    if name in _FORMATION_COLOURS:
        return _FORMATION_COLOURS[name]
    others = [n for n in dict.fromkeys(names_in_order) if n not in _FORMATION_COLOURS]
    return _SPARE_COLOURS[others.index(name) % len(_SPARE_COLOURS)] if name in others else "tab:gray"


# ---------------------------------------------------------------------------
# drawing
# ---------------------------------------------------------------------------
def _new_figure(width_in: float, height_in: float) -> Figure:
    from matplotlib.figure import Figure

    return Figure(figsize=(width_in, height_in), dpi=DPI, layout="constrained")


def _save(fig: Figure, path: Path) -> Path:
    # tight bounding box: legends placed outside the axes are not part of the layout
    fig.savefig(path, dpi=DPI, bbox_inches="tight", pad_inches=0.12)
    return path


def _draw_bands(ax: Axes, run: RunData, *, label: bool) -> None:
    """Shade the formation bands; write each name at the top of its band."""
    t = run.t_s
    t0, t1 = float(t[0]), float(t[-1])
    names = [b.name for b in run.bands]
    for b in run.bands:
        a, e = max(b.t_start_s, t0), min(b.t_end_s, t1)
        if e <= a:
            continue
        colour = formation_colour(b.name, names)
        ax.axvspan(a, e, color=colour, alpha=_BAND_ALPHA, lw=0, zorder=0)
        # a name in a sliver would collide with its neighbours' names
        if label and (e - a) >= 0.035 * (t1 - t0):
            ax.text(0.5 * (a + e), 0.97, b.name, transform=ax.get_xaxis_transform(),
                    ha="center", va="top", fontsize=10, fontweight="bold", color=colour,
                    zorder=5, bbox={"fc": "white", "ec": "none", "alpha": 0.75, "pad": 1.5})
    ax.set_xlim(t0, t1)


def _set_ylim_with_headroom(ax: Axes, lim: tuple[float, float]) -> None:
    """Set y limits, leaving a strip at the top for the band names."""
    lo, hi = lim
    ax.set_ylim(lo, hi + _LABEL_HEADROOM * (hi - lo))


def _time_stack(run: RunData, path: Path, title: str,
                panels: Sequence[dict[str, Any]]) -> Path:
    """Stacked time plots sharing the time axis, with formation bands.

    Each panel: ``ylabel``; ``lines`` = list of (values, kwargs); ``keep`` = values that
    must stay visible; ``min_span``; optional ``hlines`` = list of (y, kwargs);
    optional ``ylim`` (limits used instead of :func:`robust_limits`; the band-name
    strip is still added on top); optional ``yticks`` (candidate tick values).
    """
    n = len(panels)
    fig = _new_figure(10.0, max(2.4 * n + 0.9, 5.0))
    axes = fig.subplots(n, 1, sharex=True, squeeze=False)[:, 0]
    t = run.t_s
    for ax, panel in zip(axes, panels):
        for values, kw in panel["lines"]:
            ax.plot(t, values, **kw)
        for y, kw in panel.get("hlines", ()):
            ax.axhline(y, **kw)
        if "ylim" in panel:
            lim = panel["ylim"]
        else:
            lim = robust_limits([v for v, _ in panel["lines"]], panel.get("keep", ()),
                                min_span=panel.get("min_span", 1e-6))
        _set_ylim_with_headroom(ax, lim)
        _draw_bands(ax, run, label=True)
        if "yticks" in panel:
            lo, hi = ax.get_ylim()
            ticks = np.asarray(panel["yticks"])
            ax.set_yticks(ticks[(ticks >= lo) & (ticks <= hi)])
        ax.set_ylabel(panel["ylabel"])
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    axes[-1].set_xlabel("time t (s)")
    fig.suptitle(f"{title} — {run.title}")
    return _save(fig, path)


def plot_position(run: RunData, path: Path) -> Path:
    """north x, east y, altitude −z (m) against time, reference dashed."""
    c = run.columns
    panels = []
    for label, val, ref in (("north x (m)", c["x_m"], c["ref_x_m"]),
                            ("east y (m)", c["y_m"], c["ref_y_m"]),
                            ("altitude −z (m)", -c["z_m"], -c["ref_z_m"])):
        panels.append({
            "ylabel": label,
            "lines": [(val, {"color": "tab:blue", "lw": 1.2, "label": "true"}),
                      (ref, {"color": "black", "lw": 1.0, "ls": "--", "label": "reference"})],
            "keep": [ref],
            # 10 cm minimum span: hover errors of ~1 cm stay visible without magnifying
            # millimetre jitter into a full-height wiggle
            "min_span": 0.1,
        })
    return _time_stack(run, path, "position", panels)


def plot_attitude(run: RunData, path: Path) -> Path:
    """Roll, pitch, yaw (deg) of the true state against the attitude reference."""
    c = run.columns
    yaw, ref_yaw = yaw_for_display(c["yaw_rad"], c["ref_yaw_rad"])
    panels = []
    for label, val, ref in (("roll φ (deg)", c["roll_rad"], c["ref_roll_rad"]),
                            ("pitch θ (deg)", c["pitch_rad"], c["ref_pitch_rad"]),
                            ("yaw ψ (deg)", yaw, ref_yaw)):
        val_deg, ref_deg = np.degrees(val), np.degrees(ref)
        panels.append({
            "ylabel": label,
            # the reference comes from the position MPC on noisy estimates: drawn thin and
            # grey behind the true state so that the state stays readable; its outliers
            # are treated like the state's (robust range of both is shown)
            "lines": [(ref_deg, {"color": "0.35", "lw": 0.8, "ls": "--", "label": "reference",
                                 "zorder": 2}),
                      (val_deg, {"color": "tab:blue", "lw": 1.4, "label": "true", "zorder": 3})],
            "min_span": 0.5,  # deg; a perfect hover is not drawn as pure noise
        })
    return _time_stack(run, path, "attitude (true state)", panels)


def plot_torques(run: RunData, path: Path) -> Path:
    """Torque commands with the ±limit constraint lines."""
    c = run.columns
    lim = run.torque_limit_nm
    window = max(1, int(round(MEAN_WINDOW_S / float(np.median(np.diff(run.t_s))))))
    panels = []
    for label, key, colour in (("τx (N·m)", "torque_cmd_x_nm", "tab:blue"),
                               ("τy (N·m)", "torque_cmd_y_nm", "tab:orange"),
                               ("τz (N·m)", "torque_cmd_z_nm", "tab:green")):
        lo, hi = robust_limits([c[key]], keep=[-1.2 * lim, 1.2 * lim], margin_frac=0.0)
        panels.append({
            "ylabel": label,
            # commands computed from noisy estimates fill a band; the moving mean shows
            # the part that is not noise (switch transients, a turn's torque)
            "lines": [(c[key], {"color": colour, "lw": 0.8, "alpha": 0.8,
                                "label": f"{label.split()[0]} command"}),
                      (moving_mean(c[key], window), {"color": "black", "lw": 1.0,
                                                     "label": f"{MEAN_WINDOW_S:g} s moving mean"})],
            "hlines": [(lim, {"color": "tab:red", "ls": "--", "lw": 1.0, "label": f"±{lim:g} N·m limit"}),
                       (-lim, {"color": "tab:red", "ls": "--", "lw": 1.0})],
            "ylim": (lo, hi),
        })
    return _time_stack(run, path, "torque commands", panels)


#: Motors/arms 1,2 drawn wide underneath and 3,4 thin on top: symmetric formations give
#: pairs of identical curves (1 = 4, 2 = 3 in T), which would otherwise hide each other.
_PAIR_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red")
_PAIR_WIDTHS = (3.2, 3.2, 1.1, 1.1)
_PAIR_ALPHAS = (0.55, 0.55, 1.0, 1.0)


def plot_motors(run: RunData, path: Path) -> Path:
    """The four motor thrusts (N)."""
    c = run.columns
    lines = [(c[f"motor_{i}_n"], {"color": _PAIR_COLOURS[i - 1], "lw": _PAIR_WIDTHS[i - 1],
                                  "alpha": _PAIR_ALPHAS[i - 1],
                                  "label": f"motor {i} ({MOTOR_POSITIONS[i - 1]})"})
             for i in range(1, 5)]
    return _time_stack(run, path, "motor thrusts", [{
        "ylabel": "thrust (N)", "lines": lines, "keep": [0.0], "min_span": 0.5}])


def plot_arms(run: RunData, path: Path) -> Path:
    """The four arm angles (deg); 0° = arm sideways, 90° = along the body axis."""
    c = run.columns
    styles = ("-", "-", "--", ":")
    lines = [(np.degrees(c[f"arm_{i}_rad"]),
              {"color": _PAIR_COLOURS[i - 1], "lw": _PAIR_WIDTHS[i - 1] * 0.9 + 0.4,
               "alpha": _PAIR_ALPHAS[i - 1], "ls": styles[i - 1],
               "label": f"arm {i} ({MOTOR_POSITIONS[i - 1]})"})
             for i in range(1, 5)]
    lim = robust_limits([v for v, _ in lines], keep=[0.0, 90.0], margin_frac=0.05)
    return _time_stack(run, path, "arm (servo) angles",
                       [{"ylabel": "arm angle θ (deg)\n0° sideways · 90° along body", "lines": lines,
                         "ylim": lim, "yticks": np.arange(-90.0, 181.0, 15.0)}])


def _is_point(*coords_m: np.ndarray, tol_m: float = 1e-3) -> bool:
    """True if every coordinate stays within ``tol_m`` (a hover reference)."""
    for x in coords_m:
        f = x[np.isfinite(x)]
        if f.size and float(f.max() - f.min()) > tol_m:
            return False
    return True


def _switch_points(run: RunData) -> list[tuple[FormationBand, int]]:
    """Bands after the first, with the row index at which each begins."""
    t = run.t_s
    out = []
    for b in run.bands[1:]:
        if t[0] < b.t_start_s <= t[-1]:
            out.append((b, int(np.searchsorted(t, b.t_start_s))))
    return out


def _segments_by_band(run: RunData) -> list[tuple[FormationBand, slice]]:
    """Row ranges of each band (overlapping by one row so the path stays connected)."""
    t = run.t_s
    out = []
    for b in run.bands:
        i0 = int(np.searchsorted(t, b.t_start_s, side="left"))
        i1 = int(np.searchsorted(t, b.t_end_s, side="right"))
        if i1 - i0 >= 1:
            out.append((b, slice(max(i0 - 1, 0), min(i1 + 1, len(t)))))
    return out


def plot_path_top(run: RunData, path: Path) -> Path:
    """Top view: east y right, north x up, equal aspect, formation changes marked."""
    c = run.columns
    fig = _new_figure(8.5, 7.0)
    ax = fig.add_subplot()
    names = [b.name for b in run.bands]
    # a hover is a few-centimetre blob: show at least 10 cm (the paper's hover error bound
    # is 4 cm) so that millimetre wander is not magnified into a scribble
    xs = np.concatenate((c["y_m"], c["ref_y_m"]))
    ys = np.concatenate((c["x_m"], c["ref_x_m"]))
    xlo, xhi = robust_limits([xs], margin_frac=0.06, min_span=0.1, percentiles=(0.0, 100.0))
    ylo, yhi = robust_limits([ys], margin_frac=0.06, min_span=0.1, percentiles=(0.0, 100.0))
    ax.plot(c["ref_y_m"], c["ref_x_m"], color="black", ls="--", lw=1.1, label="reference",
            zorder=2)
    # a reference that hardly moves at this scale (a hover) is a dashed line hidden under
    # the path: mark where it ends so that the target is visible
    if _is_point(c["ref_x_m"], c["ref_y_m"], tol_m=0.05 * max(xhi - xlo, yhi - ylo)):
        ax.plot(c["ref_y_m"][-1], c["ref_x_m"][-1], marker="+", ms=18, mew=2, color="black",
                ls="none", label="reference end point", zorder=6)
    seen: set[str] = set()
    for b, sl in _segments_by_band(run):
        ax.plot(c["y_m"][sl], c["x_m"][sl], color=formation_colour(b.name, names), lw=1.6,
                label=None if b.name in seen else f"path in {b.name}", zorder=3)
        seen.add(b.name)
    ax.plot(c["y_m"][0], c["x_m"][0], marker="s", ms=7, color="black", ls="none",
            label=f"start (t = {run.t_s[0]:.1f} s)", zorder=4)
    for b, i in _switch_points(run):
        ax.plot(c["y_m"][i], c["x_m"][i], marker="o", ms=8, mfc="none", mew=2,
                color=formation_colour(b.name, names), ls="none",
                label=f"switch to {b.name} at {b.t_start_s:.1f} s", zorder=5)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlim(xlo, xhi)
    ax.set_ylim(ylo, yhi)
    ax.set_xlabel("east y (m)")
    ax.set_ylabel("north x (m)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8, frameon=False)
    ax.set_title(f"path, top view — {run.title}")
    return _save(fig, path)


def _centred(lim: tuple[float, float], span: float) -> tuple[float, float]:
    """Limits of width ``span`` centred on ``lim``."""
    mid = 0.5 * (lim[0] + lim[1])
    return mid - 0.5 * span, mid + 0.5 * span


def plot_path_3d(run: RunData, path: Path) -> Path:
    """3-D path against the reference, altitude −z up (drawn east-north-up)."""
    import mpl_toolkits.mplot3d  # noqa: F401  registers the "3d" projection

    c = run.columns
    fig = _new_figure(9.0, 7.5)
    ax = fig.add_subplot(projection="3d")
    names = [b.name for b in run.bands]
    east, north, up = c["y_m"], c["x_m"], -c["z_m"]
    r_east, r_north, r_up = c["ref_y_m"], c["ref_x_m"], -c["ref_z_m"]
    ax.plot(r_east, r_north, r_up, color="black", ls="--", lw=1.2, label="reference")
    if _is_point(r_east, r_north, r_up, tol_m=0.01):  # a zero-length dashed line is invisible
        ax.scatter([r_east[-1]], [r_north[-1]], [r_up[-1]], marker="+", s=250, linewidths=2,
                   color="black", label="reference end point")
    seen: set[str] = set()
    for b, sl in _segments_by_band(run):
        ax.plot(east[sl], north[sl], up[sl], color=formation_colour(b.name, names), lw=1.3,
                label=None if b.name in seen else f"path in {b.name}")
        seen.add(b.name)
    for b, i in _switch_points(run):
        ax.scatter([east[i]], [north[i]], [up[i]], s=40, facecolors="none",
                   edgecolors=formation_colour(b.name, names), linewidths=2,
                   label=f"switch to {b.name} at {b.t_start_s:.1f} s")
    # east and north get the same span (the 3-D box is square in plan, so the plan view
    # is undistorted); the altitude axis spans at least a quarter of that, so that
    # centimetre altitude errors of a 4 m square are not stretched to the full box height
    lims = [robust_limits(v, percentiles=(0.0, 100.0), margin_frac=0.05, min_span=0.1)
            for v in ((east, r_east), (north, r_north))]
    span = max(hi - lo for lo, hi in lims)
    ax.set_xlim(*_centred(lims[0], span))
    ax.set_ylim(*_centred(lims[1], span))
    ax.set_zlim(*robust_limits((up, r_up), percentiles=(0.0, 100.0), margin_frac=0.05,
                               min_span=max(0.1, 0.25 * span)))
    ax.set_xlabel("east y (m)")
    ax.set_ylabel("north x (m)")
    ax.set_zlabel("altitude −z (m)")
    ax.view_init(elev=25.0, azim=-60.0)
    ax.legend(loc="upper left", fontsize=8, frameon=False)
    ax.set_title(f"path, 3-D — {run.title}")
    return _save(fig, path)


#: Figure file names in the order they are written, with their drawing function.
FIGURES = (
    ("path_top.png", plot_path_top),
    ("path_3d.png", plot_path_3d),
    ("position.png", plot_position),
    ("attitude.png", plot_attitude),
    ("torques.png", plot_torques),
    ("motors.png", plot_motors),
    ("arms.png", plot_arms),
)


def plot_run(run_dir: Path) -> list[Path]:
    """Draw every figure of a run folder into the folder.

    Parameters
    ----------
    run_dir : Path
        Folder with ``timeseries.csv`` (required) and ``summary.json`` (optional).

    Returns
    -------
    list[Path]
        The PNG files written, in the order of :data:`FIGURES`.

    Raises
    ------
    RunFileError
        (a ``ConfigError``/``ValueError``) missing or malformed input, naming the file
        and the problem; nothing is written in that case.
    """
    run = load_run(Path(run_dir))
    return [draw(run, run.run_dir / name) for name, draw in FIGURES]
