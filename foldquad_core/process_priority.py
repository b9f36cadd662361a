"""CPU use of the real-time processes: ``--nice N`` and ``--rt-priority N`` of foldquad-sitl
and foldquad-fc, and one BLAS thread.

On a flight computer the control loop runs above everything else (PX4 gives its
threads real-time priorities where the OS lets it). A SITL shares its machine with
whatever else runs there, and the Linux scheduler may take the CPU from the control
thread in the middle of a tick: in the 10-minute soak most deadline misses were such
preemptions (``deadline_misses_preempted`` in fc_summary.json), some of them at nice −10.

- A negative **niceness** gives the process a larger share of the CPU under contention
  (nice −10 weighs ~10x nice 0 in the kernel's fair scheduler), but a fair share is still
  a share: a runnable peer can hold the CPU for a few milliseconds.
- A **real-time priority** (``SCHED_FIFO``, as PX4 on Linux) puts the calling thread
  above every fair-scheduled task: it runs as soon as it is runnable, and is never
  preempted by them. The kernel's real-time throttling (``sched_rt_runtime_us``, 95 % by
  default) keeps a runaway thread from freezing the machine. A ``SCHED_FIFO`` thread must
  not busy-wait, since it would starve the fair tasks of its core while it spins: the
  callers turn the HIL link's receive spin off when the priority is granted
  (:class:`foldquad_core.hil.stream.MavlinkStream` ``spin_s``).

Both need root or CAP_SYS_NICE: without it the process runs on at its normal priority
and says so once.

**BLAS threads.** numpy's OpenBLAS starts a thread pool as large as the machine and
splits larger products across it. For the small matrices of a solver rebuild that only
costs: on a 2-core machine a position-MPC rebuild took p50 8–12 ms with two BLAS threads
and 1.65 ms with one (``foldquad bench rebuild``), and the second thread spins on the core
the other vehicle process needs. :func:`limit_blas_threads` sets one
(threadpoolctl, which knows every BLAS that numpy and scipy may load). OpenBLAS starts its
pool when it loads, so a process that only limits it afterwards has already paid for the
threads: ~0.1 s of CPU at each start of a vehicle process on this 2-core machine.
:mod:`foldquad_core.one_blas_thread`, imported before numpy, makes it load with one.
"""

from __future__ import annotations

import argparse
import os
import sys

#: The range of a Linux niceness.
NICE_MIN, NICE_MAX = -20, 19
#: The range of a Linux SCHED_FIFO priority.
RT_PRIORITY_MIN, RT_PRIORITY_MAX = 1, 99
#: The environment variables a BLAS reads its thread count from when it loads.
BLAS_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def check_nice(value: str) -> int:
    """argparse ``type=``: an integer niceness in [-20, 19] (the error names the value)."""
    try:
        n = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer in [{NICE_MIN}, {NICE_MAX}], got {value!r}") from None
    if not NICE_MIN <= n <= NICE_MAX:
        raise argparse.ArgumentTypeError(f"must be in [{NICE_MIN}, {NICE_MAX}], got {n}")
    return n


def set_niceness(nice: int) -> str | None:
    """Set this process's niceness (call before any thread starts: threads inherit it).

    Returns None when it took effect, else one line saying why not (no permission to
    raise the priority): the caller prints it and runs on.
    """
    try:
        os.setpriority(os.PRIO_PROCESS, 0, int(nice))
    except PermissionError:
        return (f"cannot set niceness {nice} (raising the priority needs root or CAP_SYS_NICE); "
                f"running at niceness {os.getpriority(os.PRIO_PROCESS, 0)}")
    return None


def check_rt_priority(value: str) -> int:
    """argparse ``type=``: an integer SCHED_FIFO priority in [1, 99] (the error names the value)."""
    try:
        n = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"must be an integer in [{RT_PRIORITY_MIN}, {RT_PRIORITY_MAX}], got {value!r}") from None
    if not RT_PRIORITY_MIN <= n <= RT_PRIORITY_MAX:
        raise argparse.ArgumentTypeError(f"must be in [{RT_PRIORITY_MIN}, {RT_PRIORITY_MAX}], got {n}")
    return n


def set_realtime_priority(priority: int) -> str | None:
    """Put the calling thread under ``SCHED_FIFO`` at ``priority`` (threads it starts later
    inherit it; threads already running keep theirs).

    Returns None when it took effect, else one line saying why not (no permission, or an
    OS without real-time scheduling): the caller prints it and runs on.
    """
    if not hasattr(os, "sched_setscheduler"):
        return f"cannot set real-time priority {priority}: this OS has no SCHED_FIFO; running at normal priority"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
    except PermissionError:
        return (f"cannot set real-time priority {priority} (SCHED_FIFO needs root or CAP_SYS_NICE, "
                f"or an RLIMIT_RTPRIO); running at normal priority")
    except OSError as exc:
        # EPERM-like refusals inside containers without real-time bandwidth (cgroup cpu.rt_runtime_us = 0)
        return f"cannot set real-time priority {priority} ({exc.strerror}); running at normal priority"
    return None


def realtime_priority_in_force() -> bool:
    """True when the calling thread runs under a real-time policy (SCHED_FIFO or SCHED_RR)."""
    if not hasattr(os, "sched_getscheduler"):
        return False
    return os.sched_getscheduler(0) in (os.SCHED_FIFO, os.SCHED_RR)


def limit_blas_threads(n: int = 1) -> int:
    """Limit BLAS to ``n`` threads for the rest of the process: every BLAS loaded so far
    (numpy's and scipy's OpenBLAS) now, and any loaded later through the environment
    (``OPENBLAS_NUM_THREADS``, ``OMP_NUM_THREADS``, read when a library loads).

    Returns how many loaded BLAS libraries run at ``n`` threads.
    """
    from threadpoolctl import threadpool_info, threadpool_limits  # lazy: only the vehicle processes need it

    for var in BLAS_THREAD_VARS:
        os.environ[var] = str(int(n))
    threadpool_limits(limits=int(n), user_api="blas")
    return sum(1 for lib in threadpool_info() if lib.get("user_api") == "blas" and lib.get("num_threads") == n)


def scheduling_in_force() -> dict:
    """What the calling thread runs under, for the summaries: policy (``"fifo"``, ``"rr"``,
    ``"other"``, ...), real-time priority (0 outside a real-time policy), niceness and the
    threads of each loaded BLAS (threadpoolctl; about a millisecond, so call it once)."""
    names = {getattr(os, k): k[len("SCHED_"):].lower() for k in
             ("SCHED_OTHER", "SCHED_FIFO", "SCHED_RR", "SCHED_BATCH", "SCHED_IDLE") if hasattr(os, k)}
    out: dict = {"policy": None, "rt_priority": 0, "nice": os.getpriority(os.PRIO_PROCESS, 0)}
    if hasattr(os, "sched_getscheduler"):
        out["policy"] = names.get(os.sched_getscheduler(0), "unknown")
        out["rt_priority"] = os.sched_getparam(0).sched_priority
    from threadpoolctl import threadpool_info

    out["blas_threads"] = [lib.get("num_threads") for lib in threadpool_info() if lib.get("user_api") == "blas"]
    return out


def add_priority_options(parser: argparse.ArgumentParser) -> None:
    """``--nice N`` and ``--rt-priority N`` (foldquad-sitl and foldquad-fc)."""
    parser.add_argument("--nice", type=check_nice, default=None, metavar="N",
                        help="scheduling niceness of the process, -20..19 (negative = higher priority under CPU "
                             "contention; needs root or CAP_SYS_NICE, else a warning and normal priority)")
    parser.add_argument("--rt-priority", type=check_rt_priority, default=None, metavar="N",
                        help="run the loop thread under SCHED_FIFO at priority 1..99, above every normal process "
                             "(the HIL receive spin is then off; needs root or CAP_SYS_NICE, else a warning and "
                             "normal priority)")


def apply_priority_options(args: argparse.Namespace, prog: str) -> None:
    """Apply ``--nice`` / ``--rt-priority`` to the calling (loop) thread; print one line for each
    that could not take effect (the process runs on at its normal priority)."""
    for why_not in (set_niceness(args.nice) if args.nice is not None else None,
                    set_realtime_priority(args.rt_priority) if args.rt_priority is not None else None):
        if why_not is not None:
            print(f"{prog}: {why_not}", file=sys.stderr, flush=True)


__all__ = ["NICE_MAX", "NICE_MIN", "add_priority_options", "apply_priority_options", "RT_PRIORITY_MAX", "RT_PRIORITY_MIN", "check_nice", "check_rt_priority",
           "limit_blas_threads", "realtime_priority_in_force", "scheduling_in_force", "set_niceness",
           "set_realtime_priority"]
