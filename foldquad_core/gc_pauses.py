"""Garbage-collector pauses of a real-time process: fewer, shorter, and counted.

CPython's cyclic collector stops every thread of the process while it runs. A full
(generation-2) collection walks every tracked object: in ``foldquad-fc`` after start-up
(numpy, scipy, pyarrow, pymavlink's dialect, both MPCs' QPs — about 50 000 objects) that
is 10–13 ms on a quiet machine, longer than the 10 ms control tick, and it comes at a
moment chosen by the allocator (measured: ``gc.collect()`` right after start-up).
Almost all of those objects live for the whole run, so after start-up they are moved to
the permanent generation (:func:`freeze_startup_heap`, ``gc.freeze``): later collections
only walk what was allocated since (measured: 0.001 ms right after the freeze). This is
the standard treatment for latency-sensitive CPython services; the collector stays on,
so reference cycles created while flying are still reclaimed.

:class:`GcPauseMonitor` times every collection (``gc.callbacks``) so that the process
summaries say how often the collector ran and how long the longest pause was.
"""

from __future__ import annotations

import gc
import time

#: A pause at least this long is counted separately, ms (a tenth of the 100 Hz tick).
LONG_PAUSE_MS = 1.0


def freeze_startup_heap() -> int:
    """Collect once, then move every surviving object to the permanent generation.

    Call when start-up is over (imports done, QPs built, logs warmed up) and before the
    loop. Returns the number of objects frozen.
    """
    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()


class GcPauseMonitor:
    """Count and time the collector's runs per generation (a ``gc.callbacks`` hook).

    Use :meth:`install` once and :meth:`summary` for the figures; :meth:`uninstall`
    removes the hook (tests).
    """

    def __init__(self, long_pause_ms: float = LONG_PAUSE_MS) -> None:
        self.long_pause_ms = float(long_pause_ms)
        self.collections = [0, 0, 0]
        self.total_ms = [0.0, 0.0, 0.0]
        self.max_ms = [0.0, 0.0, 0.0]
        self.long_pauses = 0
        self._t0: float | None = None

    def _callback(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
            return
        if self._t0 is None:
            return
        ms = (time.perf_counter() - self._t0) * 1e3
        self._t0 = None
        g = min(max(int(info.get("generation", 0)), 0), 2)
        self.collections[g] += 1
        self.total_ms[g] += ms
        if ms > self.max_ms[g]:
            self.max_ms[g] = ms
        if ms >= self.long_pause_ms:
            self.long_pauses += 1

    def install(self) -> "GcPauseMonitor":
        if self._callback not in gc.callbacks:
            gc.callbacks.append(self._callback)
        return self

    def uninstall(self) -> None:
        if self._callback in gc.callbacks:
            gc.callbacks.remove(self._callback)

    def summary(self) -> dict:
        """``collections``, ``total_ms`` and ``max_ms`` per generation, ``long_pauses``
        (at least ``long_pause_ms``) and the number of objects frozen at start-up."""
        return {"collections": list(self.collections),
                "total_ms": [round(v, 3) for v in self.total_ms],
                "max_ms": [round(v, 3) for v in self.max_ms],
                "long_pause_ms": self.long_pause_ms, "long_pauses": self.long_pauses,
                "frozen_objects": gc.get_freeze_count()}


__all__ = ["GcPauseMonitor", "LONG_PAUSE_MS", "freeze_startup_heap"]
