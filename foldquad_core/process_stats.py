"""Process statistics: resource figures read from /proc (Linux), and late ticks (deadline misses)."""

from __future__ import annotations

import resource
import time


def peak_rss_mb(pid: int | str = "self") -> float | None:
    """Peak resident set size (VmHWM) of a process from /proc, MB (None where unavailable)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return round(int(line.split()[1]) / 1024.0, 1)
    except OSError:
        return None
    return None


# --------------------------------------------------------------------------------------
# Deadline misses: late ticks, counted and explained (real time)
# --------------------------------------------------------------------------------------
#: A late tick whose thread ran less than this fraction of its wall time, with no context switch,
#: is counted ``deadline_misses_not_running`` (the time was taken outside the process).
NOT_RUNNING_CPU_FRACTION = 0.5
#: How many late ticks are listed one by one (all are counted).
MAX_MISSES_LISTED = 100


def thread_usage() -> tuple[int, int, int, float]:
    """(involuntary context switches, voluntary context switches, major page faults, CPU time in
    s) of the calling thread so far (Linux ``getrusage(RUSAGE_THREAD)`` and
    ``CLOCK_THREAD_CPUTIME_ID``; ~2 µs, read once per batch in real time only)."""
    ru = resource.getrusage(getattr(resource, "RUSAGE_THREAD", resource.RUSAGE_SELF))
    return ru.ru_nivcsw, ru.ru_nvcsw, ru.ru_majflt, time.thread_time()


class DeadlineMisses:
    """Ticks whose compute exceeded the tick, and what kept each from its CPU.

    Counts into ``counters`` (the process's counter dict, keys ``deadline_misses``,
    ``deadline_misses_preempted`` (an involuntary context switch of this thread),
    ``deadline_misses_blocked`` (a voluntary one: I/O, a full pipe), ``deadline_misses_page_faults``,
    ``deadline_misses_during_rebuild`` (a QP rebuild in progress) and
    ``deadline_misses_not_running`` (never switched out yet ran less than
    :data:`NOT_RUNNING_CPU_FRACTION` of the wall time: hypervisor steal or interrupts)) and lists
    the first :data:`MAX_MISSES_LISTED` (simulation time, compute, CLOCK_MONOTONIC start, to line
    them up with other processes' records).
    """

    def __init__(self, counters: dict[str, int]) -> None:
        self.counters = counters
        self.listed: list[dict] = []
        self._batch_usage: tuple[int, int, int, float] | None = None

    def start_batch(self, realtime: bool) -> None:
        """A batch of input arrived: the thread's usage now (real time only: lockstep has no deadline)."""
        self._batch_usage = thread_usage() if realtime else None

    def count(self, compute_us: float, t_us: int, rebuild_running: bool = False) -> None:
        """A late tick at simulation time ``t_us`` that took ``compute_us`` from its batch's arrival."""
        c = self.counters
        c["deadline_misses"] += 1
        if len(self.listed) < MAX_MISSES_LISTED:
            self.listed.append({"t_s": round(t_us * 1e-6, 3), "compute_us": round(compute_us, 1),
                                "monotonic_start_s": round(time.monotonic() - compute_us * 1e-6, 6)})
        if rebuild_running:
            c["deadline_misses_during_rebuild"] += 1
        if self._batch_usage is None:
            return
        nivcsw, nvcsw, majflt, cpu_s = thread_usage()
        b_nivcsw, b_nvcsw, b_majflt, b_cpu_s = self._batch_usage
        if nivcsw > b_nivcsw:
            c["deadline_misses_preempted"] += 1
        if nvcsw > b_nvcsw:
            c["deadline_misses_blocked"] += 1
        if majflt > b_majflt:
            c["deadline_misses_page_faults"] += 1
        if (nivcsw == b_nivcsw and nvcsw == b_nvcsw
                and (cpu_s - b_cpu_s) * 1e6 < NOT_RUNNING_CPU_FRACTION * compute_us):
            # never switched out by this kernel, yet it ran for less than half the wall time:
            # the time went to the hypervisor (steal) or to interrupts, not to this process
            c["deadline_misses_not_running"] += 1
