"""foldquad_core/process_stats.py: late ticks counted and explained (DeadlineMisses)."""

from __future__ import annotations

import time

from foldquad_core.process_stats import MAX_MISSES_LISTED, DeadlineMisses, thread_usage

KEYS = ("deadline_misses", "deadline_misses_preempted", "deadline_misses_page_faults",
        "deadline_misses_during_rebuild", "deadline_misses_blocked", "deadline_misses_not_running")


def _counters() -> dict[str, int]:
    return {k: 0 for k in KEYS}


def test_lockstep_misses_are_counted_and_listed_without_forensics():
    # GIVEN lockstep (no deadline forensics: the thread's usage is not read)
    c = _counters()
    d = DeadlineMisses(c)
    d.start_batch(realtime=False)
    # WHEN 105 late ticks of 12.5 ms, the last 5 during a QP rebuild
    for k in range(105):
        d.count(12_500.0, k * 10_000, rebuild_running=k >= 100)
    # THEN all are counted, the first 100 listed with their simulation time and compute
    assert c["deadline_misses"] == 105 and c["deadline_misses_during_rebuild"] == 5
    assert len(d.listed) == MAX_MISSES_LISTED == 100
    assert d.listed[3]["t_s"] == 0.03 and d.listed[3]["compute_us"] == 12_500.0
    # the wall-clock start is the miss's end minus its compute time: in the past, within this test
    assert d.listed[0]["monotonic_start_s"] <= time.monotonic() - 0.0125 + 1e-6
    assert all(c[k] == 0 for k in ("deadline_misses_preempted", "deadline_misses_blocked",
                                   "deadline_misses_page_faults", "deadline_misses_not_running"))


def test_a_tick_that_slept_is_counted_blocked():
    # GIVEN real time: the batch's thread usage is taken at its arrival
    c = _counters()
    d = DeadlineMisses(c)
    d.start_batch(realtime=True)
    # WHEN the tick blocks (a sleep is a voluntary context switch) and is late
    time.sleep(0.02)
    d.count(20_000.0, 0)
    # THEN it is counted as blocked; a 20 ms sleep ran almost no CPU, but it was switched out,
    # so it is not "not running" (that needs no switch at all)
    assert c["deadline_misses"] == 1 and c["deadline_misses_blocked"] == 1
    assert c["deadline_misses_not_running"] == 0


def test_thread_usage_counts_up():
    a = thread_usage()
    time.sleep(0.005)
    x = sum(i * i for i in range(200_000))   # some CPU time on this thread
    b = thread_usage()
    assert x > 0 and b[1] > a[1] and b[3] > a[3]   # a voluntary switch (the sleep) and CPU time
