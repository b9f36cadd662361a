"""``foldquad campaign FILE.yaml [--out DIR] [--workers N] [--scheduler ADDRESS] [--resume] [--keep-runs]``.

Exit codes: 0 every run flew (whatever its acceptance), 1 some runs are error rows, 2 a bad
campaign file or option (one line naming the key, before anything runs), 130 interrupted
(the finished runs are in the results; ``--resume`` continues).
"""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

from foldquad_core.config import ConfigError

EXIT_OK, EXIT_FAILED_RUNS, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


def add_campaign_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", help="campaign YAML (or a name in configs/campaigns)")
    p.add_argument("--out", help="results folder (default runs/campaign-<name>)")
    p.add_argument("--workers", type=int, help="LocalCluster worker processes (default: the machine's cores)")
    p.add_argument("--scheduler", help="address of an existing Dask scheduler, e.g. tcp://host:8786 "
                   "(the workers need the project installed)")
    p.add_argument("--resume", action="store_true", help="skip the runs that already have an ok row in DIR")
    p.add_argument("--keep-runs", action="store_true",
                   help="keep every run's summary.json + timeseries.csv in DIR/runs/ (on the workers' filesystem)")
    p.add_argument("--no-report", action="store_true", help="skip report.html and its figures")


def _sigterm(_signum, _frame):
    raise KeyboardInterrupt


def campaign_command(args: argparse.Namespace) -> int:
    from foldquad.campaign.executor import execute, open_client, previous_rows, runs_to_fly
    from foldquad.campaign.progress import Progress
    from foldquad.campaign.spec import load_campaign

    if args.workers is not None and args.workers < 1:
        print(f"foldquad campaign: --workers: must be >= 1 (got {args.workers})", file=sys.stderr)
        return EXIT_USAGE
    if args.workers is not None and args.scheduler is not None:
        print("foldquad campaign: --workers and --scheduler are exclusive (the cluster has its own workers)",
              file=sys.stderr)
        return EXIT_USAGE
    spec = load_campaign(args.file)      # ConfigError -> one line, exit 2 (foldquad/cli.py)
    out = Path(args.out) if args.out else Path("runs") / f"campaign-{spec.name}"
    if args.resume:
        previous_rows(spec, out)         # a foreign results file is a usage error before the cluster starts
    elif (out / "results.parquet").exists():
        print(f"foldquad campaign: {out}/results.parquet exists: pass --resume to continue it, or another --out",
              file=sys.stderr)
        return EXIT_USAGE
    where = f"scheduler {args.scheduler}" if args.scheduler else \
        f"a LocalCluster of {args.workers or 'one worker per core'}"
    left = runs_to_fly(spec, out, args.resume)
    if left:
        print(f"campaign {spec.name}: {len(spec.runs)} runs ({spec.runner} runner) on {where}; varied: "
              f"{', '.join(spec.varied) or 'nothing'}")
    else:
        print(f"campaign {spec.name}: all {len(spec.runs)} runs have an ok row in {out}: nothing left to fly, "
              "no cluster started")
    old = signal.signal(signal.SIGTERM, _sigterm)
    try:
        if not left:
            outcome = execute(spec, out, None, resume=args.resume, keep_runs=args.keep_runs, progress=Progress())
        else:
            with open_client(args.workers, args.scheduler) as client:
                outcome = execute(spec, out, client, resume=args.resume, keep_runs=args.keep_runs,
                                  progress=Progress())
    except ConfigError:
        raise
    except KeyboardInterrupt:
        print("foldquad campaign: interrupted while starting or stopping the cluster", file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        signal.signal(signal.SIGTERM, old)
    ok = [r for r in outcome.rows if r["status"] == "ok"]
    acc = sum(1 for r in ok if r.get("accepted"))
    print(f"{len(outcome.rows)}/{len(spec.runs)} runs in {outcome.results_path} ({outcome.new_rows} new in "
          f"{outcome.run_wall_s:.1f} s on {outcome.workers} workers, {outcome.skipped} kept from before); "
          f"{len(outcome.rows) - len(ok)} error rows; acceptance {acc}/{len(ok)} of the flown runs")
    for r in outcome.rows:
        if r["status"] != "ok":
            print(f"  run {r['run_index']} ({r['run_id']}): {r['error']}", file=sys.stderr)
    if not args.no_report and outcome.rows:
        from foldquad.campaign.report import write_report
        html = write_report(spec, outcome.rows, out)
        print(f"report: {html}")
    if outcome.interrupted:
        return EXIT_INTERRUPTED
    return EXIT_FAILED_RUNS if len(ok) < len(outcome.rows) else EXIT_OK


__all__ = ["add_campaign_arguments", "campaign_command"]
