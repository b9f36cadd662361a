"""Scheduling priority of the real-time processes (``--nice N`` of foldquad-sitl and foldquad-fc).

On a flight computer the control loop runs above everything else (PX4 gives its
threads real-time priorities where the OS lets it). A SITL shares its machine with
whatever else runs there, and the Linux scheduler may take the CPU from the control
thread in the middle of a tick: in the 10-minute soak every deadline miss was such a
preemption (``deadline_misses_preempted`` in fc_summary.json). A negative niceness gives
the process a larger share of the CPU under contention (nice −10 weighs ~10x nice 0 in
the kernel's fair scheduler) without the risks of a real-time policy for a process that
spins between ticks. Lowering niceness needs root or CAP_SYS_NICE: without it the
process runs on at its normal priority and says so once.
"""

from __future__ import annotations

import argparse
import os

#: The range of a Linux niceness.
NICE_MIN, NICE_MAX = -20, 19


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


__all__ = ["NICE_MAX", "NICE_MIN", "check_nice", "set_niceness"]
