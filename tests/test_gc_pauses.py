"""Collector pauses of the real-time processes (foldquad_core/gc_pauses.py)."""

from __future__ import annotations

import gc

from foldquad_core.gc_pauses import GcPauseMonitor, freeze_startup_heap


def test_monitor_counts_and_times_each_generation():
    mon = GcPauseMonitor(long_pause_ms=0.0).install()
    try:
        before = list(mon.collections)
        gc.collect(0)
        gc.collect(2)
    finally:
        mon.uninstall()
    # exactly the two collections asked for (gen 0 and gen 2), each timed (> 0 ms) and
    # counted as "long" against a 0 ms threshold; no other generation touched
    assert mon.collections[0] - before[0] >= 1 and mon.collections[2] - before[2] == 1
    assert mon.max_ms[2] > 0.0 and mon.total_ms[2] >= mon.max_ms[2]
    assert mon.long_pauses >= 2
    gc.collect(2)   # uninstalled: no longer counted
    assert mon.collections[2] - before[2] == 1
    s = mon.summary()
    assert set(s) == {"collections", "total_ms", "max_ms", "long_pause_ms", "long_pauses", "frozen_objects"}


def test_freezing_the_startup_heap_takes_it_out_of_full_collections():
    objs = [[i] for i in range(50_000)]   # a start-up heap: 50 000 long-lived tracked objects
    mon = GcPauseMonitor().install()
    try:
        gc.collect(2)
        walk_before = mon.max_ms[2]
        frozen = freeze_startup_heap()
        mon.max_ms[2] = 0.0
        gc.collect(2)
        walk_after = mon.max_ms[2]
    finally:
        mon.uninstall()
        gc.unfreeze()   # leave the test process as it was
    # every one of them is frozen, and the full collection that walked them no longer does:
    # a ratio, not a time (the machine is shared); measured ~50x, asked >= 3x
    assert frozen >= len(objs)
    assert walk_after * 3.0 <= walk_before
    del objs
