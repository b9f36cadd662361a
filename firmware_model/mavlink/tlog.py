"""Telemetry log of the ground-station links: every MAVLink packet in and out, as a ``.tlog``.

The format is the one MAVProxy writes and MAVExplorer, ``mavlogdump.py`` and pymavlink's
``mavutil.mavlink_connection("x.tlog")`` read: per packet, the wall-clock time as an
8-byte big-endian count of microseconds since the Unix epoch, then the raw packet bytes
(MAVLink 1 or 2, signature included). One record per packet, never per datagram (a reader
expects a time stamp before every packet).

:class:`TlogWriter` buffers in the file object and flushes at least once per wall second
(``flush_if_due``, called by :meth:`GcsLink.poll <firmware_model.mavlink.gcs_link.GcsLink.poll>`
every few milliseconds), so a ``kill -9`` of the controller loses at most the last second.
"""

from __future__ import annotations

import struct
import time
from collections.abc import Callable
from pathlib import Path

#: Default file name in a run or log folder.
TLOG_FILE = "gcs.tlog"
_STAMP = struct.Struct(">Q")


class TlogWriter:
    """Append packets to a ``.tlog`` file.

    Parameters
    ----------
    path : path
        Created (or truncated).
    flush_interval_s : float
        Longest wall time a written packet may stay in the process's buffer, s.
    clock : callable
        Monotonic clock for the flush interval, s.
    wall_clock : callable
        Time stamps, s since the Unix epoch (``time.time``).
    """

    def __init__(self, path: str | Path, *, flush_interval_s: float = 1.0,
                 clock: Callable[[], float] = time.monotonic, wall_clock: Callable[[], float] = time.time) -> None:
        if not flush_interval_s > 0.0:
            raise ValueError(f"flush_interval_s must be > 0, got {flush_interval_s!r}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        self.flush_interval_s = float(flush_interval_s)
        self._clock = clock
        self._wall = wall_clock
        self._last_flush_s = clock()
        self._dirty = False
        self.packets = 0
        self.closed = False

    def write(self, packet: bytes | bytearray) -> None:
        """One packet, stamped now (wall clock)."""
        if self.closed or not packet:
            return
        self._file.write(_STAMP.pack(int(self._wall() * 1e6)))
        self._file.write(packet)
        self.packets += 1
        self._dirty = True

    def flush_if_due(self) -> None:
        """Hand the buffered packets to the OS if ``flush_interval_s`` has passed."""
        now = self._clock()
        if self._dirty and now - self._last_flush_s >= self.flush_interval_s:
            self.flush()

    def flush(self) -> None:
        self._last_flush_s = self._clock()
        if not self.closed:
            self._file.flush()
            self._dirty = False

    def close(self) -> None:
        if not self.closed:
            self._file.flush()
            self._file.close()
            self.closed = True


__all__ = ["TLOG_FILE", "TlogWriter"]
