"""The campaign's progress line: runs done, failed, elapsed and the time left.

On a terminal it redraws one line (``\\r``); into a file or a pipe it prints a line at most
every ``interval_s`` and at the end, so logs stay short.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO

BAR_WIDTH = 24


def _clock(seconds: float) -> str:
    s = int(round(max(0.0, seconds)))
    h, rest = divmod(s, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


class Progress:
    """Progress of a campaign (``update`` once per finished run)."""

    def __init__(self, stream: TextIO | None = None, interval_s: float = 10.0) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.interval_s = interval_s
        self.total = self.done = self.failed = self.skipped = 0
        self.t0 = time.perf_counter()
        self._last = -1e9

    def start(self, total: int, skipped: int = 0) -> None:
        self.total, self.skipped = total, skipped
        self.done = skipped
        self.t0 = time.perf_counter()
        if skipped:
            print(f"resume: {skipped} of {total} runs already in the results, skipped", file=self.stream)
        self._draw(force=True)

    def update(self, row: dict) -> None:
        self.done += 1
        if row.get("status") != "ok":
            self.failed += 1
        self._draw(force=self.done == self.total)

    def line(self) -> str:
        elapsed = time.perf_counter() - self.t0
        new = self.done - self.skipped
        left = self.total - self.done
        eta = "?" if new == 0 else _clock(elapsed / new * left)
        frac = self.done / self.total if self.total else 1.0
        bar = "#" * int(round(frac * BAR_WIDTH))
        return (f"[{bar:<{BAR_WIDTH}}] {self.done}/{self.total} runs, {self.failed} failed, "
                f"{_clock(elapsed)} elapsed, {eta} left")

    def _draw(self, force: bool = False) -> None:
        now = time.perf_counter()
        if self.tty:
            self.stream.write("\r" + self.line() + "\x1b[K")
            self.stream.flush()
        elif force or now - self._last >= self.interval_s:
            print(self.line(), file=self.stream, flush=True)
            self._last = now

    def finish(self, interrupted: bool) -> None:
        if self.tty:
            self.stream.write("\n")
        if interrupted:
            print(f"interrupted: {self.done - self.skipped} runs finished this time, kept in the results "
                  f"(--resume continues)", file=self.stream)
        self.stream.flush()


__all__ = ["Progress"]
