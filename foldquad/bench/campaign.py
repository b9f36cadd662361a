"""``foldquad bench campaign``: the same campaign on 1 and on 2 Dask workers, in one invocation.

Runs ``configs/campaigns/bench.yaml`` (16 in-process 20 s hovers) twice, each time on a new
LocalCluster, and prints both wall times (first submission to last row; the cluster's
start-up is printed apart), the speedup, and the scheduler's overhead per run: with one
worker the runs go one after the other, so ``wall − Σ task times`` is what Dask adds
(submission, scheduling, transfer of the task and its row), divided by the number of runs
and compared with the mean task time. Targets on the 2-core machine: speedup ≥ 1.7×,
overhead ≤ 5 % of a run. The load average before each pass and the tasks' CPU share
(their CPU time / wall time; 1.0 = each worker had a core to itself) are printed too:
other processes on the machine take cores from the workers, and then no speedup of 2
workers on 2 cores can reach 2.

It also checks that both passes gave the same table (every column but ``timing_*``).
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path

from foldquad_core.config import CONFIGS_DIR

BENCH_CAMPAIGN = CONFIGS_DIR / "campaigns" / "bench.yaml"
SPEEDUP_TARGET = 1.7
OVERHEAD_TARGET_PCT = 5.0


def _pass(spec, workers: int, out: Path) -> dict:
    from foldquad.campaign.executor import execute, open_client

    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    with open_client(workers) as client:
        started = time.perf_counter() - t0
        outcome = execute(spec, out, client)
    tasks = [r["timing_task_s"] for r in outcome.rows]
    cpu = [r["timing_task_cpu_s"] for r in outcome.rows]
    errors = [r for r in outcome.rows if r["status"] != "ok"]
    if errors:
        raise RuntimeError(f"bench campaign: {len(errors)} runs failed: {errors[0]['error']}")
    return {"workers": workers, "wall_s": round(outcome.run_wall_s, 3), "startup_s": round(started + outcome.startup_s, 3),
            "task_s_sum": round(sum(tasks), 3), "task_s_mean": round(sum(tasks) / len(tasks), 4),
            # CPU time / wall time of the tasks: 1.0 = each worker had a core to itself
            "task_cpu_share": round(sum(cpu) / sum(tasks), 3),
            "load_avg_1min_before": round(load, 2), "rows": outcome.rows}


def bench_campaign(campaign: str | Path = BENCH_CAMPAIGN) -> dict:
    from foldquad.campaign.results import identity_columns
    from foldquad.campaign.spec import load_campaign

    spec = load_campaign(campaign)
    with tempfile.TemporaryDirectory(prefix="foldquad-bench-campaign-") as tmp:
        one = _pass(spec, 1, Path(tmp) / "w1")
        two = _pass(spec, 2, Path(tmp) / "w2")
    n = len(spec.runs)
    overhead = (one["wall_s"] - one["task_s_sum"]) / n
    cols = identity_columns(list(one["rows"][0]))
    same = all({c: a.get(c) for c in cols} == {c: b.get(c) for c in cols} for a, b in zip(one["rows"], two["rows"]))
    for p in (one, two):
        del p["rows"]
    return {"campaign": spec.name, "runs": n, "cores": os.cpu_count(), "one_worker": one, "two_workers": two,
            "speedup": round(one["wall_s"] / two["wall_s"], 3),
            "overhead_per_run_s": round(overhead, 4),
            "overhead_pct_of_run": round(100.0 * overhead / one["task_s_mean"], 2),
            "identical_tables": same,
            "targets": {"speedup": SPEEDUP_TARGET, "overhead_pct_of_run": OVERHEAD_TARGET_PCT}}


def run_bench(json_output: bool = False) -> dict:
    r = bench_campaign()
    if json_output:
        print(json.dumps(r))
        return r
    a, b = r["one_worker"], r["two_workers"]
    print(f"campaign {r['campaign']}: {r['runs']} runs, machine has {r['cores']} cores")
    for p in (a, b):
        print(f"  {p['workers']} worker{'s' if p['workers'] > 1 else ''}: wall {p['wall_s']:.2f} s "
              f"(cluster start {p['startup_s']:.2f} s apart), tasks {p['task_s_sum']:.2f} s in total, "
              f"mean {p['task_s_mean']:.3f} s, CPU share {p['task_cpu_share']:.2f}; load average before "
              f"{p['load_avg_1min_before']}")
    print(f"  speedup {r['speedup']:.2f}x (target >= {SPEEDUP_TARGET}x)")
    print(f"  scheduler overhead {1e3 * r['overhead_per_run_s']:.1f} ms per run = {r['overhead_pct_of_run']:.2f} % "
          f"of a run (target <= {OVERHEAD_TARGET_PCT} %)")
    print(f"  same table on 1 and 2 workers (timing columns aside): {'yes' if r['identical_tables'] else 'NO'}")
    return r
