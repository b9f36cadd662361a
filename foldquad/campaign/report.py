"""``DIR/report.html`` of a campaign, with its figures also as PNG in ``DIR/figures/``.

* ``acceptance.png`` — the fraction of flown runs that keep the scenario's bounds, against
  each varied factor (one line per scenario / model mode when those vary);
* ``metric_<name>.png`` — each summary metric against each varied factor (box plots; a
  factor with more than :data:`MAX_LEVELS` values is cut into quantile bins);
* ``paired_controllers.png`` / ``paired_modes.png`` — when the controller (any number of them)
  or the model mode varies: runs that differ only in it (same seed, same everything else)
  paired, each level − the baseline (``paper``; ``switching``) per metric, mean with a 95 %
  confidence interval (Student t over the pairs), relative to the baseline's mean;
* tables: the worst runs with their parameters (failed acceptance first, then the largest
  ``bound_ratio``), the error rows, the paired statistics.
"""

from __future__ import annotations

import html
import math
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from foldquad.campaign.spec import FACTORS, CampaignSpec

#: A factor with more distinct values than this is binned (quantiles) in the figures.
MAX_LEVELS = 12
N_BINS = 4
WORST_RUNS = 10
CONFIDENCE = 0.95
#: Metrics drawn against every factor and compared between the model modes: (column, label, scale, unit).
METRICS = (
    ("pos_err_max_x_m", "max |error| x", 1e3, "mm"),
    ("pos_err_max_y_m", "max |error| y", 1e3, "mm"),
    ("pos_err_max_z_m", "max |error| z", 1e3, "mm"),
    ("pos_err_rms_x_m", "RMS error x", 1e3, "mm"),
    ("torque_max_x_nm", "max |tau x|", 1e3, "mN m"),
    ("torque_max_y_nm", "max |tau y|", 1e3, "mN m"),
    ("torque_max_z_nm", "max |tau z|", 1e3, "mN m"),
    ("constraint_violations", "constraint violations", 1.0, "ticks"),
    ("bound_ratio", "measured / bound (worst)", 1.0, ""),
)


def _levels(values: list) -> tuple[list, list[str]]:
    """(level of each value, ordered level labels); numbers with many values are binned."""
    present = [v for v in values if v is not None]
    distinct = sorted(set(present), key=lambda v: (isinstance(v, str), v))
    if len(distinct) <= MAX_LEVELS or not all(isinstance(v, (int, float)) for v in distinct):
        labels = [f"{v:g}" if isinstance(v, float) else str(v) for v in distinct]
        index = {v: labels[i] for i, v in enumerate(distinct)}
        return [index.get(v) for v in values], labels
    edges = np.quantile(np.asarray(present, dtype=float), np.linspace(0, 1, N_BINS + 1))
    labels = [f"{edges[i]:.3g}-{edges[i + 1]:.3g}" for i in range(N_BINS)]
    out = []
    for v in values:
        if v is None:
            out.append(None)
            continue
        i = int(np.searchsorted(edges, v, side="right")) - 1
        out.append(labels[min(max(i, 0), N_BINS - 1)])
    return out, labels


def _groups(spec: CampaignSpec, rows: list[dict], factor: str) -> tuple[list[str], list[str]]:
    """Group label of each row (scenario / controller / model mode when they vary and are not ``factor``)."""
    keys = [k for k in ("scenario", "controller", "model_mode") if k in spec.varied and k != factor]
    labels = [" ".join(str(r.get(k)) for k in keys) or "all" for r in rows]
    return labels, sorted(set(labels))


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _grid(n: int) -> tuple[int, int]:
    cols = min(3, max(1, n))
    return math.ceil(n / cols), cols


def acceptance_figure(spec: CampaignSpec, rows: list[dict], path: Path) -> Path | None:
    flown = [r for r in rows if r["status"] == "ok"]
    factors = list(spec.varied)
    if not flown or not factors:
        return None
    plt = _plt()
    nr, nc = _grid(len(factors))
    fig, axes = plt.subplots(nr, nc, figsize=(4.6 * nc, 3.4 * nr), squeeze=False)
    for ax, factor in zip(axes.flat, factors):
        lv, labels = _levels([r.get(factor) for r in flown])
        gl, groups = _groups(spec, flown, factor)
        for gi, g in enumerate(groups):
            rate = []
            for lab in labels:
                sel = [r for r, l, gg in zip(flown, lv, gl) if l == lab and gg == g]
                rate.append(100.0 * sum(bool(r.get("accepted")) for r in sel) / len(sel) if sel else np.nan)
            # groups that coincide stay visible: a small offset, alternating markers and dashes
            off = (gi - (len(groups) - 1) / 2) * 0.06
            ax.plot(np.arange(len(labels)) + off, rate, marker="os^vD"[gi % 5], ls=("-", "--")[gi % 2],
                    label=g, alpha=0.85)
        ax.set_xticks(range(len(labels)))
        ax.set_xticklabels(labels, rotation=30 if len(labels) > 4 else 0, fontsize=8)
        ax.set_ylim(-5, 105)
        ax.set_xlabel(factor)
        ax.set_ylabel("acceptance (%)")
        ax.grid(alpha=0.3)
        if len(groups) > 1:
            ax.legend(fontsize=7)
    for ax in list(axes.flat)[len(factors):]:
        ax.set_visible(False)
    total = sum(bool(r.get("accepted")) for r in flown)
    fig.suptitle(f"{spec.name}: {total}/{len(flown)} flown runs keep the bounds ({100 * total / len(flown):.0f} %)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def metric_figure(spec: CampaignSpec, rows: list[dict], metric: tuple, path: Path) -> Path | None:
    col, label, scale, unit = metric
    flown = [r for r in rows if r["status"] == "ok" and r.get(col) is not None]
    factors = list(spec.varied)
    if not flown or not factors:
        return None
    plt = _plt()
    nr, nc = _grid(len(factors))
    fig, axes = plt.subplots(nr, nc, figsize=(4.6 * nc, 3.4 * nr), squeeze=False)
    for ax, factor in zip(axes.flat, factors):
        lv, labels = _levels([r.get(factor) for r in flown])
        gl, groups = _groups(spec, flown, factor)
        width = 0.8 / len(groups)
        for gi, g in enumerate(groups):
            data, pos = [], []
            for li, lab in enumerate(labels):
                vals = [r[col] * scale for r, l, gg in zip(flown, lv, gl) if l == lab and gg == g]
                if vals:
                    data.append(vals)
                    pos.append(li - 0.4 + width * (gi + 0.5))
            if data:
                bp = ax.boxplot(data, positions=pos, widths=width * 0.9, patch_artist=True, manage_ticks=False)
                color = f"C{gi}"
                for b in bp["boxes"]:
                    b.set_facecolor(color)
                    b.set_alpha(0.5)
                ax.plot([], [], color=color, lw=6, alpha=0.5, label=g)
        ax.set_xticks(range(len(labels)))
        ax.set_xticklabels(labels, rotation=30 if len(labels) > 4 else 0, fontsize=8)
        if col == "bound_ratio":
            ax.axhline(1.0, color="k", lw=0.8, ls=":")     # < 1: every bound kept
            vals = [r[col] for r in flown if r[col] > 0]
            if vals and max(vals) / min(vals) > 20:
                ax.set_yscale("log")
        ax.set_xlabel(factor)
        ax.set_ylabel(f"{label} ({unit})" if unit else label)
        ax.grid(alpha=0.3)
        if len(groups) > 1:
            ax.legend(fontsize=7)
    for ax in list(axes.flat)[len(factors):]:
        ax.set_visible(False)
    fig.suptitle(f"{spec.name}: {label}")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


#: Factors whose levels the report compares pairwise (runs identical but for it), with the
#: level every other one is measured against and the figure's file name.
COMPARED_FACTORS = (("controller", "paper", "paired_controllers.png"), ("model_mode", "switching", "paired_modes.png"),
                    ("morph_preview", "0", "paired_morph.png"))


def compared_factors(spec: CampaignSpec) -> list[tuple[str, str, str]]:
    """The :data:`COMPARED_FACTORS` that ``spec`` varies."""
    return [c for c in COMPARED_FACTORS if c[0] in spec.varied]


def paired_stats(rows: list[dict], factor: str, baseline: str | None = None) -> list[dict]:
    """Runs that differ only in ``factor`` paired: every other level − ``baseline`` per metric.

    Any number of levels (two model modes, N controllers). ``baseline`` defaults to the first
    level in sorted order. Each pair has the same seed and every other factor equal; a level's
    statistics use only the groups where both it and the baseline flew. Per scope (``all`` and
    each scenario when several) and metric: the mean difference with a 95 % Student-t interval
    over the pairs, both means, and how many runs of each kept the bounds.

    Returns
    -------
    list of dict
        Keys ``scope, metric, label, unit, scale, pairs, factor, baseline, level, baseline_mean,
        level_mean, diff_mean, ci_low, ci_high, baseline_accepted, level_accepted``.
    """
    params = [k for k in FACTORS if k != factor]
    by_key: dict[tuple, dict[str, dict]] = defaultdict(dict)
    for r in rows:
        if r["status"] == "ok" and r.get(factor) is not None:
            by_key[tuple(str(r.get(k)) for k in params)][str(r[factor])] = r
    levels = sorted({lv for d in by_key.values() for lv in d})
    if baseline is None:
        baseline = levels[0] if levels else None
    if baseline not in levels or len(levels) < 2:
        return []
    from scipy import stats

    out = []
    for level in [lv for lv in levels if lv != baseline]:
        pairs = [(d[baseline], d[level]) for d in by_key.values() if baseline in d and level in d]
        if not pairs:
            continue
        scenarios = sorted({str(a.get("scenario")) for a, _ in pairs})
        for scope in ["all", *scenarios] if len(scenarios) > 1 else scenarios:
            sel = [(a, b) for a, b in pairs if scope == "all" or str(a.get("scenario")) == scope]
            for col, label, scale, unit in METRICS:
                ok = [(a, b) for a, b in sel if a.get(col) is not None and b.get(col) is not None]
                base = np.array([a[col] for a, _ in ok], float)
                other = np.array([b[col] for _, b in ok], float)
                n = base.size
                if n == 0:
                    continue
                d = other - base
                mean = float(d.mean())
                half = (float(stats.t.ppf(0.5 + CONFIDENCE / 2, n - 1) * d.std(ddof=1) / math.sqrt(n))
                        if n > 1 else math.nan)
                out.append({"scope": scope, "metric": col, "label": label, "unit": unit, "scale": scale,
                            "pairs": n, "factor": factor, "baseline": baseline, "level": level,
                            "baseline_mean": float(base.mean()), "level_mean": float(other.mean()),
                            "diff_mean": mean, "ci_low": mean - half, "ci_high": mean + half,
                            "baseline_accepted": sum(bool(a.get("accepted")) for a, _ in sel),
                            "level_accepted": sum(bool(b.get("accepted")) for _, b in sel)})
    return out


def paired_mode_stats(rows: list[dict]) -> list[dict]:
    """:func:`paired_stats` over ``model_mode`` (LPV − switching), with the two means also under
    the names ``switching_mean`` / ``lpv_mean`` (and ``*_accepted``)."""
    out = []
    for s in paired_stats([r for r in rows if r.get("model_mode") in ("switching", "lpv")], "model_mode",
                          "switching"):
        out.append(s | {"switching_mean": s["baseline_mean"], "lpv_mean": s["level_mean"],
                        "switching_accepted": s["baseline_accepted"], "lpv_accepted": s["level_accepted"]})
    return out


def paired_figure(stats_rows: list[dict], spec: CampaignSpec, path: Path) -> Path | None:
    """Each level − the baseline per metric, % of the baseline mean, 95 % CI (one marker per
    level and scope)."""
    if not stats_rows:
        return None
    plt = _plt()
    factor, baseline = stats_rows[0]["factor"], stats_rows[0]["baseline"]
    series = sorted({(s["level"], s["scope"]) for s in stats_rows}, key=lambda k: (k[0], k[1] != "all", k[1]))
    fig, ax = plt.subplots(figsize=(9.0, min(9.0, 0.35 * len(METRICS) * max(1, len(series)) ** 0.5 + 2.0)))
    for si, (level, scope) in enumerate(series):
        sel = [s for s in stats_rows if s["level"] == level and s["scope"] == scope]
        ys, xs, lo, hi = [], [], [], []
        for s in sel:
            if s["baseline_mean"] == 0.0:
                continue            # no relative change from zero (the table has the difference)
            i = [m[0] for m in METRICS].index(s["metric"])
            base = abs(s["baseline_mean"])
            ys.append(i + (si - (len(series) - 1) / 2) * min(0.25, 0.8 / len(series)))
            xs.append(100 * s["diff_mean"] / base)
            lo.append(100 * (s["diff_mean"] - s["ci_low"]) / base if math.isfinite(s["ci_low"]) else 0.0)
            hi.append(100 * (s["ci_high"] - s["diff_mean"]) / base if math.isfinite(s["ci_high"]) else 0.0)
        if not xs:
            continue
        ax.errorbar(xs, ys, xerr=[lo, hi], fmt="os^vD"[si % 5], capsize=3,
                    label=f"{level} - {baseline}, {scope} ({sel[0]['pairs']} pairs)")
    ax.axvline(0.0, color="k", lw=0.8)
    ax.set_yticks(range(len(METRICS)))
    ax.set_yticklabels([m[1] for m in METRICS], fontsize=8)
    ax.invert_yaxis()
    ax.set_xlabel(f"level - {baseline}, % of the {baseline} mean ({100 * CONFIDENCE:.0f} % CI over paired runs)")
    spread = [abs(100 * s["diff_mean"] / s["baseline_mean"]) for s in stats_rows if s["baseline_mean"] != 0.0]
    if spread and max(spread) > 1000:          # a controller 30x worse must not flatten the others to a line
        ax.set_xscale("symlog", linthresh=100.0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title(f"{spec.name}: paired runs (same seed and factors),\neach {factor} against {baseline}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def worst_runs(rows: list[dict], n: int = WORST_RUNS) -> list[dict]:
    flown = [r for r in rows if r["status"] == "ok"]
    return sorted(flown, key=lambda r: (bool(r.get("accepted")), -(r.get("bound_ratio") or 0.0)))[:n]


def _fmt(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.4g}"
    return html.escape(str(v))


def _table(rows: list[dict], cols: list[str]) -> str:
    head = "".join(f"<th>{html.escape(c)}</th>" for c in cols)
    body = "".join("<tr>" + "".join(f"<td>{_fmt(r.get(c))}</td>" for c in cols) + "</tr>" for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def write_report(spec: CampaignSpec, rows: list[dict], out_dir: Path) -> Path:
    """Draw the figures and write ``out_dir/report.html``; returns its path."""
    fig_dir = out_dir / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    flown = [r for r in rows if r["status"] == "ok"]
    errors = [r for r in rows if r["status"] != "ok"]
    figures: list[tuple[str, Path]] = []
    p = acceptance_figure(spec, rows, fig_dir / "acceptance.png")
    if p:
        figures.append(("Acceptance against each factor", p))
    for m in METRICS:
        p = metric_figure(spec, rows, m, fig_dir / f"metric_{m[0]}.png")
        if p:
            figures.append((f"{m[1]} against each factor", p))
    compared = []
    for factor, baseline, png in compared_factors(spec):
        st = paired_stats(rows, factor, baseline if baseline in {str(r.get(factor)) for r in flown} else None)
        fp = paired_figure(st, spec, fig_dir / png)
        if fp:
            compared.append((factor, st, fp))
    acc = sum(bool(r.get("accepted")) for r in flown)
    parts = [f"<h1>Campaign {html.escape(spec.name)}</h1>",
             f"<p>{html.escape(spec.description)}</p>",
             f"<p>File <code>{html.escape(spec.file)}</code>, runner <b>{spec.runner}</b>; {len(rows)} of "
             f"{len(spec.runs)} runs in the results: {len(flown)} flown, {len(errors)} error rows. "
             f"<b>{acc}/{len(flown)} flown runs ({100 * acc / max(1, len(flown)):.1f} %) keep the scenario's "
             f"bounds.</b> Varied: {html.escape(', '.join(spec.varied) or 'nothing')}.</p>"]
    per_scen = defaultdict(lambda: [0, 0])
    for r in flown:
        per_scen[str(r.get("scenario"))][0] += bool(r.get("accepted"))
        per_scen[str(r.get("scenario"))][1] += 1
    parts.append("<ul>" + "".join(f"<li>{html.escape(s)}: {a}/{n} accepted</li>" for s, (a, n) in
                                  sorted(per_scen.items())) + "</ul>")
    for title, fp in figures[:1]:
        parts.append(f"<h2>{html.escape(title)}</h2><img src='figures/{fp.name}'>")
    parts.append("<h2>Worst runs</h2>")
    wcols = ["run_index", "run_id", *spec.varied, "bound_ratio", "accepted", "acceptance_failures"]
    parts.append(_table(worst_runs(rows), wcols))
    for factor, st, fp in compared:
        parts.append(f"<h2>Each {html.escape(factor)} against {html.escape(st[0]['baseline'])} (paired runs)</h2>"
                     f"<img src='figures/{fp.name}'>")
        prow = [{"scope": s["scope"], "metric": s["label"], "unit": s["unit"], "pairs": s["pairs"],
                 factor: f"{s['level']} - {s['baseline']}",
                 f"{s['baseline']} mean": s["baseline_mean"] * s["scale"], "level mean": s["level_mean"] * s["scale"],
                 "difference": s["diff_mean"] * s["scale"],
                 f"{100 * CONFIDENCE:.0f} % CI": f"[{s['ci_low'] * s['scale']:.4g}, {s['ci_high'] * s['scale']:.4g}]",
                 "accepted baseline / level": f"{s['baseline_accepted']} / {s['level_accepted']}"} for s in st]
        parts.append(_table(prow, list(prow[0])))
    for title, fp in figures[1:]:
        parts.append(f"<h2>{html.escape(title)}</h2><img src='figures/{fp.name}'>")
    if errors:
        parts.append("<h2>Error rows</h2>")
        parts.append(_table(errors, ["run_index", "run_id", *spec.varied, "error"]))
    style = ("body{font-family:sans-serif;max-width:1400px;margin:1em auto}table{border-collapse:collapse;"
             "font-size:12px}td,th{border:1px solid #ccc;padding:2px 6px}img{max-width:100%}")
    doc = (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>campaign {html.escape(spec.name)}</title>"
           f"<style>{style}</style></head><body>{''.join(parts)}</body></html>\n")
    out = out_dir / "report.html"
    out.write_text(doc)
    return out


__all__ = ["COMPARED_FACTORS", "METRICS", "acceptance_figure", "compared_factors", "paired_mode_stats", "paired_stats",
           "worst_runs", "write_report"]
