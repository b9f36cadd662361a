"""The machine-stall probe (foldquad/bench/machine_stalls.py): its pure parts, and a short run."""

from __future__ import annotations

import json
import subprocess
import sys

from foldquad.bench.machine_stalls import STALL_S, misses_in_gaps, summarize


def _probe(*gaps):
    return {"seconds": 10.0, "rt_priority_refused": None,
            "stall_list": [{"start_s": a, "gap_ms": g, "cpu_ms": 0.1, "switched_out": False} for a, g in gaps]}


def test_a_miss_is_in_a_stall_when_their_spans_overlap():
    probes = [_probe((100.000, 30.0)), _probe((200.0, 8.0))]
    misses = [
        {"monotonic_start_s": 99.990, "compute_us": 12_000.0},   # 99.990..100.002: overlaps 100.000..100.030
        {"monotonic_start_s": 100.0305, "compute_us": 11_000.0},  # starts 0.5 ms after the stall ended: slack 1 ms
        {"monotonic_start_s": 150.0, "compute_us": 40_000.0},     # no stall near it
        {"monotonic_start_s": 200.0075, "compute_us": 10_500.0},  # inside the other CPU's stall
        {"monotonic_start_s": 200.0105, "compute_us": 10_500.0},  # 2.5 ms after it ended: beyond the slack
    ]
    assert misses_in_gaps(misses, probes) == [True, True, False, True, False]
    assert misses_in_gaps(misses, probes, slack_s=0.0) == [True, False, False, True, False]
    assert misses_in_gaps(misses, []) == [False] * 5


def test_summary_counts_by_length_over_all_probes():
    s = summarize([_probe((1.0, 6.0), (2.0, 12.0)), _probe((3.0, 25.0))])
    assert (s["probes"], s["stalls_over_5ms"], s["stalls_over_10ms"], s["stalls_over_20ms"]) == (2, 3, 2, 1)
    assert s["max_gap_ms"] == 25.0 and s["rt_priority_refused"] == []
    assert summarize([])["max_gap_ms"] == 0.0


def test_a_short_probe_runs_and_accounts_for_its_loop(tmp_path):
    # 0.5 s of 1 ms sleeps: a few hundred wake-ups at least (even on a loaded machine), every
    # recorded stall longer than STALL_S, and the file written whatever the priority allowed
    out = tmp_path / "p.json"
    subprocess.run([sys.executable, "-m", "foldquad.bench.machine_stalls", "--probe-cpu", "0", "--seconds", "0.5",
                    "--out", str(out)], check=True, timeout=60)
    r = json.loads(out.read_text())
    assert r["cpu"] == 0 and 100 <= r["iterations"] <= 500 and 0.5 <= r["seconds"] < 2.0
    assert r["stalls"] == len(r["stall_list"])
    assert all(s["gap_ms"] > STALL_S * 1e3 for s in r["stall_list"])
    assert r["max_gap_ms"] == max((s["gap_ms"] for s in r["stall_list"]), default=0.0)
