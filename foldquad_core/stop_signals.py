"""SIGINT / SIGTERM / SIGHUP as a stop request (how a by-hand process ends, as PX4 SITL).

While a process sets itself up or waits for its peer (accept, connect) a signal raises
:class:`StopRequested` at once. Inside the flight loop (:meth:`StopSignals.deferred`) it
only records the request: the loops check :attr:`StopSignals.requested` at every tick and
every bounded wait, finish the tick, flush their logs, say goodbye to the peer and exit 0
— never interrupted in the middle of writing a log batch.
"""

from __future__ import annotations

import signal
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

#: Signals that stop a process (Ctrl-C, kill/systemd/supervisor, the terminal closed).
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class StopRequested(Exception):
    """A stop signal arrived outside the flight loop (names the signal)."""

    def __init__(self, signal_name: str) -> None:
        super().__init__(f"stopped by {signal_name}")
        self.signal_name = signal_name


class StopSignals:
    """Installs handlers for :data:`STOP_SIGNALS` (main thread only) and records the first."""

    def __init__(self) -> None:
        self.signal_name: str | None = None
        self._defer = False
        self._saved: dict[int, Any] = {}

    @property
    def requested(self) -> bool:
        return self.signal_name is not None

    def _on_signal(self, signum: int, frame: Any) -> None:
        if self.signal_name is None:
            self.signal_name = signal.Signals(signum).name
        if not self._defer:
            raise StopRequested(self.signal_name)

    def install(self) -> "StopSignals":
        for s in STOP_SIGNALS:
            self._saved[s] = signal.signal(s, self._on_signal)
        return self

    def restore(self) -> None:
        for s, h in self._saved.items():
            signal.signal(s, h)
        self._saved.clear()

    def hold(self) -> None:
        """From now on a signal only sets :attr:`requested` (while logs close at exit)."""
        self._defer = True

    @contextmanager
    def deferred(self) -> Iterator[None]:
        """Inside: a signal only sets :attr:`requested`. A request made before entering raises."""
        if self.signal_name is not None:
            raise StopRequested(self.signal_name)
        self._defer = True
        try:
            yield
        finally:
            self._defer = False


__all__ = ["STOP_SIGNALS", "StopRequested", "StopSignals"]
