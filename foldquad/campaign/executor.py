"""Running a campaign's runs as Dask tasks, on a LocalCluster or on an existing cluster.

The same code path serves both: :func:`open_client` gives a ``distributed.Client`` either to
a new ``LocalCluster`` (one single-threaded worker process per core by default, loopback
only) or to the scheduler at ``--scheduler``; :func:`execute` submits one task per run
(:func:`foldquad.campaign.task.run_task`), collects rows as they finish, rewrites
``results.parquet`` as it goes, shows the progress and stops cleanly on Ctrl-C (the
unfinished tasks are cancelled, the finished rows stay).

A run whose worker dies (a crash, the OOM killer) is flown once more; if that worker dies
too, the task's ``KilledWorker`` becomes an error row. The LocalCluster's scheduler has
``allowed-failures`` 1 and ``worker-saturation`` 1.0 (a worker holds only the run it flies,
so no queued run dies with it); an existing cluster uses its own settings (docs/campaigns.md).
"""

from __future__ import annotations

import contextlib
import logging
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import dask
from distributed import Client, LocalCluster, as_completed

from foldquad.campaign.progress import Progress
from foldquad.campaign.results import RESULTS_FILE, read_rows, write_results
from foldquad.campaign.spec import CampaignSpec, RunSpec
from foldquad.campaign.task import run_task
from foldquad_core.config import ConfigError

#: Minimum time between two rewrites of results.parquet while the campaign runs, s.
WRITE_INTERVAL_S = 1.0


@dataclass
class Outcome:
    """What :func:`execute` did.

    ``rows`` holds every row of the results file (kept from a previous run with
    ``--resume`` plus the new ones); ``run_wall_s`` is the time from the first submission
    to the last row (cluster start-up excluded, it is ``startup_s``).
    """

    rows: list[dict]
    new_rows: int
    failed: int
    skipped: int
    interrupted: bool
    run_wall_s: float
    startup_s: float
    workers: int
    results_path: Path
    errors: list[str] = field(default_factory=list)


def _warm(_dask_worker=None) -> str:
    """Import the task's modules on a worker (so the first run is not charged for it)."""
    import foldquad.campaign.build  # noqa: F401
    import foldquad.sim.closed_loop  # noqa: F401
    return str(os.getpid())


@contextlib.contextmanager
def open_client(workers: int | None = None, scheduler: str | None = None) -> Iterator[Client]:
    """A client to ``scheduler`` (an existing cluster) or to a new LocalCluster of ``workers``."""
    if scheduler is not None:
        try:
            client = Client(scheduler, timeout="15s")
        except OSError as exc:
            raise ConfigError("--scheduler", "--scheduler", scheduler, f"cannot connect: {exc}") from None
        try:
            yield client
        finally:
            client.close()
        return
    n = workers or os.cpu_count() or 1
    # allowed-failures 1: a run whose worker dies is flown once more on another (or the
    # restarted) worker, and is an error row if that worker dies too (a run that crashes its
    # worker would crash every one); worker-saturation 1.0: a worker holds only the run it
    # flies, so its death takes no queued, innocent run with it
    with dask.config.set({"distributed.scheduler.allowed-failures": 1,
                          "distributed.scheduler.worker-saturation": 1.0}):
        # loopback only, the scheduler's and the workers' HTTP servers included (on any free port)
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address="127.0.0.1:0", worker_dashboard_address="127.0.0.1:0",
                               silence_logs=logging.ERROR)
    try:
        client = Client(cluster)
        try:
            yield client
        finally:
            client.close()
    finally:
        cluster.close()


def run_folder(out_dir: Path, run: RunSpec) -> Path:
    return out_dir / "runs" / f"{run.index:04d}-{run.run_id}"


def previous_rows(spec: CampaignSpec, out_dir: Path) -> list[dict]:
    """Rows of an earlier run of this campaign in ``out_dir`` (for ``--resume``).

    Raises ConfigError when the file holds runs this campaign does not have (another
    campaign, or the file was edited since): resuming would mix two studies.
    """
    path = out_dir / RESULTS_FILE
    if not path.is_file():
        return []
    rows = read_rows(path)
    ids = {r.run_id: r.index for r in spec.runs}
    strangers = [r["run_id"] for r in rows if r.get("run_id") not in ids]
    if strangers:
        raise ConfigError(str(path), "run_id", strangers[0],
                          f"{len(strangers)} rows are not runs of campaign {spec.file} (another campaign or "
                          "an edited file): use another --out, or drop --resume to start over")
    return rows


def kept_rows(spec: CampaignSpec, out_dir: Path, resume: bool) -> dict[str, dict]:
    """``{run_id: row}`` of the runs ``--resume`` keeps (an ``ok`` row from before); {} without it."""
    if not resume:
        return {}
    return {r["run_id"]: r for r in previous_rows(spec, out_dir) if r.get("status") == "ok"}


def runs_to_fly(spec: CampaignSpec, out_dir: Path, resume: bool) -> list[RunSpec]:
    """The runs :func:`execute` will fly: all, or with ``resume`` those without an ``ok`` row
    (so a caller can tell that nothing is left before it starts a cluster)."""
    kept = kept_rows(spec, out_dir, resume)
    return [r for r in spec.runs if r.run_id not in kept]


def execute(spec: CampaignSpec, out_dir: Path, client: Client | None, *, resume: bool = False,
            keep_runs: bool = False, progress: Progress | None = None,
            on_row: Callable[[dict], None] | None = None) -> Outcome:
    """Run the campaign's runs on ``client`` and write ``out_dir/results.parquet``.

    With ``resume``, runs that already have an ``ok`` row are skipped; ``error`` rows are
    flown again (a time-out or crash may not recur) and replaced. ``client`` may be None
    when nothing is left to fly (:func:`runs_to_fly` is empty): the results are rewritten
    and no cluster is needed.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    kept = kept_rows(spec, out_dir, resume)
    todo = [r for r in spec.runs if r.run_id not in kept]
    if todo and client is None:
        raise ValueError(f"{len(todo)} runs left to fly and no Dask client to fly them on")
    meta = {"campaign": spec.name, "campaign_file": spec.file, "runner": spec.runner,
            "runs_total": str(len(spec.runs))}
    rows = dict(kept)
    results_path = out_dir / RESULTS_FILE
    workers = 0 if client is None else len(client.scheduler_info(n_workers=-1).get("workers", {}))
    t_start = time.perf_counter()
    if todo:
        try:
            client.run(_warm)
        except Exception:   # a worker lost during the warm-up: the tasks are rescheduled, nothing to do here
            pass
    startup = time.perf_counter() - t_start
    if progress is not None:
        progress.start(total=len(spec.runs), skipped=len(kept))
    failed = new = 0
    interrupted = False
    futures = []
    t0 = time.perf_counter()
    last_write = 0.0
    if not todo:
        write_results(out_dir, list(rows.values()), meta)
    try:
        # one batch (one graph update): the scheduler then sees all runs as one group and
        # queues them, handing a worker a new run only when it has finished one
        keep = [str(run_folder(out_dir, run).resolve()) if keep_runs else None for run in todo]
        futures = client.map(run_task, [run.as_task() for run in todo], [spec.runner] * len(todo),
                             [spec.timeout_s] * len(todo), keep, key=[f"foldquad-run-{r.run_id}" for r in todo],
                             pure=False, retries=0) if todo else []
        for fut, run in zip(futures, todo):
            fut.run_spec = run   # type: ignore[attr-defined]
        for fut in as_completed(futures) if futures else ():   # as_completed([]) needs a client
            run = fut.run_spec   # type: ignore[attr-defined]
            if fut.status == "finished":
                row = fut.result()
            else:
                row = crash_row(run, spec.runner, fut.exception())
            fut.release()
            rows[row["run_id"]] = row
            new += 1
            if row["status"] != "ok":
                failed += 1
            if on_row is not None:
                on_row(row)
            if progress is not None:
                progress.update(row)
            now = time.perf_counter()
            if now - last_write >= WRITE_INTERVAL_S or new == len(todo):
                write_results(out_dir, list(rows.values()), meta)
                last_write = now
    except KeyboardInterrupt:
        interrupted = True
        # a terminal's Ctrl-C reaches the LocalCluster's workers too; their nannies then log
        # tracebacks while the cluster closes: the interruption is reported once, by us
        logging.getLogger("distributed").setLevel(logging.CRITICAL)
        client.cancel([f for f in futures if not f.done()], force=True)
    finally:
        run_wall = time.perf_counter() - t0
        if new or interrupted:
            write_results(out_dir, list(rows.values()), meta)
        if progress is not None:
            progress.finish(interrupted)
    return Outcome(sorted(rows.values(), key=lambda r: r["run_index"]), new, failed, len(kept), interrupted,
                   run_wall, startup, workers, results_path)


def crash_row(run: RunSpec, runner: str, exc: BaseException | None) -> dict:
    """The row of a task that did not return (its worker died, or the task was lost)."""
    from foldquad.campaign.task import _param_columns

    name = type(exc).__name__ if exc is not None else "lost"
    why = "its worker died while running it (crash or out of memory)" if name == "KilledWorker" else str(exc)
    row = {"run_index": run.index, "run_id": run.run_id, "runner": runner, "status": "error",
           "error": f"{name}: {why}"[:500]}
    row.update(_param_columns(run.params))
    return row


__all__ = ["Outcome", "open_client", "execute", "previous_rows", "run_folder", "crash_row"]
