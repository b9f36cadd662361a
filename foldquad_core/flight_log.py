"""Per-tick time series streamed to disk while a process flies (crash-safe flight logs).

Both processes write their log as an **Arrow IPC stream** (``*.arrows``): a schema message
(column names, types and the process's metadata), then one record batch per flush. Why
this format (docs/mavlink.md, "Flight logs"):

* *append* is one ``write`` of a self-contained message — no footer, no index to rewrite
  (Parquet and the Arrow *file* format need a footer written at close, so a ``kill -9``
  would leave an unreadable file);
* *read* is columnar and zero-parse (``numpy`` arrays straight from the buffers, ~100×
  faster than parsing CSV text), and pyarrow is already a dependency of the readers;
* a file cut anywhere (a killed writer) reads back up to its last complete batch
  (:func:`read_flight_log` stops at the first incomplete message and says so).

:class:`FlightLogWriter` keeps at most one chunk (``chunk_rows``) in memory and writes it
out when it is full or when ``flush_interval_s`` of wall time have passed since the last
write (``flush_if_due``, called by the process loops at tick boundaries and while they
wait), so memory stays flat however long the process runs and a ``kill -9`` loses at most
the rows of the last ``flush_interval_s``. ``flush`` hands the bytes to the OS (a process
crash loses nothing written); it does not ``fsync`` (a power cut may).

Rows are float64 (time stamps in µs are exact below 2**53); a *label* column holds short
strings (e.g. the controller's model name) as an index into a label table in memory and
is written as a string column.

The writer encodes the messages itself (:mod:`foldquad_core.arrow_ipc`, numpy only): the
vehicle processes never import pyarrow (~30 MB of peak RSS each). The reader uses pyarrow.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: Extension of the log files (the IANA media type of Arrow IPC streams uses ``.arrows``).
LOG_SUFFIX = ".arrows"
#: Longest wall time a completed row stays only in memory, s (the issue: a crash loses ≤ 1 s).
DEFAULT_FLUSH_INTERVAL_S = 1.0
#: Wall time between two checkpoints of a process's summary (``*_summary.json``, ``"final":
#: false``), s: its counters survive a crash to within this; the time series to within 1 s.
SUMMARY_CHECKPOINT_S = 5.0
#: Rows kept in memory at most (≈ 40 s at 100 Hz; 32 columns × 8 B × 4096 = 1 MB).
DEFAULT_CHUNK_ROWS = 4096


def warm_up() -> None:
    """Encode a schema and a batch once, in memory (the first use of numpy's byte paths and of
    the message encoder), so that opening the log and its first flush cost little once the
    flight runs. No pyarrow: the writer does not use it."""
    from foldquad_core.arrow_ipc import FLOAT64, UTF8, record_batch_message, schema_message
    schema_message([("x", FLOAT64), ("s", UTF8)], {"k": "1"})
    record_batch_message(4, [np.zeros(4), ["a", None, "a", "a"]])


class FlightLogWriter:
    """Append rows of ``columns`` to an Arrow IPC stream file.

    Parameters
    ----------
    path : path
        The ``.arrows`` file (created, or truncated).
    columns : sequence of str
        Float64 columns, in row order.
    label_columns : sequence of str
        Members of ``columns`` that hold a label index (see :meth:`label`); written as
        string columns.
    metadata : dict
        Written in the schema (values JSON-encoded): what a reader needs to interpret the
        rows without the process's summary (tick length, rates, seed, …).
    chunk_rows : int
        Rows held in memory at most.
    flush_interval_s : float
        Wall time after which completed rows are written even if the chunk is not full, s.
    clock : callable
        Wall clock, s (``time.monotonic``).

    Usage: ``row = w.begin_row()`` (the row being built, NaN-filled), fill it,
    ``w.commit()`` (copied into the chunk). Only committed rows are ever written, so a
    flush between the two (a wait in the middle of a tick) never writes a half-filled row
    and never moves the row being built. :meth:`append` writes a complete tuple.
    """

    def __init__(self, path: str | Path, columns: Sequence[str], *, label_columns: Sequence[str] = (),
                 metadata: dict | None = None, chunk_rows: int = DEFAULT_CHUNK_ROWS,
                 flush_interval_s: float = DEFAULT_FLUSH_INTERVAL_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        from foldquad_core import arrow_ipc

        if chunk_rows < 1:
            raise ValueError(f"chunk_rows must be >= 1, got {chunk_rows}")
        if not (math.isfinite(flush_interval_s) and flush_interval_s > 0.0):
            raise ValueError(f"flush_interval_s must be > 0, got {flush_interval_s!r}")
        unknown = [c for c in label_columns if c not in columns]
        if unknown:
            raise ValueError(f"label columns {unknown} are not in columns")
        if len(set(columns)) != len(columns):
            raise ValueError("duplicate column names")
        self._ipc = arrow_ipc
        self.path = Path(path)
        self.columns = tuple(columns)
        self.index = {c: i for i, c in enumerate(self.columns)}
        self._label_idx = tuple(self.index[c] for c in label_columns)
        self._labels: dict[int, list[str]] = {i: [] for i in self._label_idx}
        self._label_lookup: dict[int, dict[str, int]] = {i: {} for i in self._label_idx}
        #: (name, "float64" | "utf8") per column, as written in the schema
        self.schema = tuple((c, arrow_ipc.UTF8 if i in self._labels else arrow_ipc.FLOAT64)
                            for i, c in enumerate(self.columns))
        self.metadata = {k: json.dumps(v) for k, v in (metadata or {}).items()}
        self.chunk_rows = int(chunk_rows)
        self.flush_interval_s = float(flush_interval_s)
        self._clock = clock
        self._buf = np.full((self.chunk_rows, len(self.columns)), np.nan)
        self._row = np.full(len(self.columns), np.nan)   # the row being built (begin_row)
        self._n = 0                 # committed rows in the buffer
        self.rows_written = 0
        self.batches_written = 0
        self._last_flush_s = clock()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        # the schema and an empty batch on disk now: a process killed before its first flush
        # still leaves a readable (empty) log
        self._file.write(arrow_ipc.schema_message(self.schema, self.metadata)
                         + arrow_ipc.record_batch_message(0, [np.zeros(0) if kind == arrow_ipc.FLOAT64 else []
                                                              for _, kind in self.schema]))
        self._file.flush()
        self.closed = False

    # -- rows ----------------------------------------------------------------------
    def begin_row(self) -> np.ndarray:
        """The row to fill (NaN-filled; the same array each time: fill it, then :meth:`commit`)."""
        self._row.fill(np.nan)
        return self._row

    def commit(self) -> None:
        """The row from :meth:`begin_row` is complete: it joins the chunk (written later)."""
        self.append(self._row)

    def append(self, values: Sequence[float]) -> None:
        """One complete row (as many values as columns); writes a full chunk first."""
        if self._n == self.chunk_rows:
            self.flush()
        self._buf[self._n] = values
        self._n += 1

    def label(self, column: str, text: str) -> float:
        """Index of ``text`` in ``column``'s label table (added on first use), as the row value."""
        i = self.index[column]
        lookup = self._label_lookup[i]
        k = lookup.get(text)
        if k is None:
            k = lookup[text] = len(self._labels[i])
            self._labels[i].append(text)
        return float(k)

    @property
    def pending_rows(self) -> int:
        """Committed rows not yet written."""
        return self._n

    # -- writing -------------------------------------------------------------------
    def seconds_until_due(self) -> float:
        """Wall time until :meth:`flush_if_due` writes (inf with nothing pending), s."""
        if self._n == 0:
            return math.inf
        return max(0.0, self._last_flush_s + self.flush_interval_s - self._clock())

    def flush_if_due(self) -> bool:
        """Write the pending rows if ``flush_interval_s`` has passed since the last write."""
        if self._n and self._clock() - self._last_flush_s >= self.flush_interval_s:
            self.flush()
            return True
        return False

    def flush(self) -> None:
        """Write the committed rows as one record batch and hand them to the OS."""
        self._last_flush_s = self._clock()
        if self.closed or self._n == 0:
            return
        block = self._buf[:self._n]
        arrays: list = []
        for j in range(len(self.columns)):
            col = block[:, j]
            if j in self._labels:
                names = self._labels[j] or [""]
                idx = np.nan_to_num(col, nan=-1).astype(np.int64).tolist()
                arrays.append([names[k] if 0 <= k < len(names) else None for k in idx])
            else:
                arrays.append(col)
        self._file.write(self._ipc.record_batch_message(self._n, arrays))
        self._file.flush()
        self.rows_written += self._n
        self.batches_written += 1
        self._n = 0

    def close(self) -> None:
        """Write what is pending and the end-of-stream marker; idempotent."""
        if self.closed:
            return
        self.flush()
        self.closed = True
        self._file.write(self._ipc.END_OF_STREAM)
        self._file.close()

    def __enter__(self) -> "FlightLogWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass(frozen=True)
class FlightLog:
    """A log read back by :func:`read_flight_log`.

    Attributes
    ----------
    columns : dict of str to numpy.ndarray
        Each shape (rows,): float64, or object (str) for label columns.
    metadata : dict
        The writer's metadata (JSON-decoded).
    rows : int
    truncated : bool
        The file ended inside a message (its writer was killed mid-write) or without
        the end-of-stream marker being reached cleanly; the rows are those of every
        complete batch.
    problem : str
        Why reading stopped early ("" when the whole file was read).
    """

    columns: dict
    metadata: dict
    rows: int
    truncated: bool
    problem: str = ""

    def column(self, name: str) -> np.ndarray:
        return self.columns[name]


class FlightLogError(ValueError):
    """The file is missing or holds no readable schema (names the file and why)."""


def read_flight_log(path: str | Path) -> FlightLog:
    """Every complete batch of an Arrow IPC stream log.

    Raises
    ------
    FlightLogError
        No such file, or not even the schema can be read (a writer killed before it
        wrote anything).
    """
    import pyarrow as pa
    import pyarrow.ipc as ipc

    p = Path(path)
    if not p.is_file():
        raise FlightLogError(f"{p}: no such log file")
    with pa.OSFile(str(p)) as src:
        try:
            reader = ipc.open_stream(src)
        except (pa.ArrowInvalid, OSError) as exc:
            raise FlightLogError(f"{p}: no readable schema ({exc})") from None
        schema = reader.schema
        batches = []
        problem = ""
        while True:
            try:
                batches.append(reader.read_next_batch())
            except StopIteration:
                break
            except (pa.ArrowInvalid, OSError) as exc:
                problem = f"stopped at an incomplete batch after {sum(b.num_rows for b in batches)} rows ({exc})"
                break
    meta = {k.decode(): json.loads(v.decode()) for k, v in (schema.metadata or {}).items()}
    cols: dict[str, np.ndarray] = {}
    for j, f in enumerate(schema):
        chunks = [b.column(j) for b in batches]
        if pa.types.is_string(f.type):
            cols[f.name] = np.array([v for c in chunks for v in c.to_pylist()], dtype=object)
        else:
            cols[f.name] = (np.concatenate([c.to_numpy(zero_copy_only=False) for c in chunks])
                            if chunks else np.zeros(0))
    rows = sum(b.num_rows for b in batches)
    return FlightLog(cols, meta, rows, truncated=bool(problem), problem=problem)


def flush_with_checkpoint(log: "FlightLogWriter | None", last_checkpoint_s: float,
                          write_checkpoint) -> float:
    """Write a log's completed rows if due (once per flush interval), and when they were
    written call ``write_checkpoint()`` at most every :data:`SUMMARY_CHECKPOINT_S` (a file
    replaced by rename costs more, and in real time every blocking call can cost the process
    its CPU). Returns the time of the last checkpoint (monotonic s), to pass in next time.
    """
    if log is not None and log.flush_if_due():
        now = time.monotonic()
        if now - last_checkpoint_s >= SUMMARY_CHECKPOINT_S:
            write_checkpoint()
            return now
    return last_checkpoint_s


__all__ = ["flush_with_checkpoint", "warm_up", "DEFAULT_CHUNK_ROWS", "DEFAULT_FLUSH_INTERVAL_S", "SUMMARY_CHECKPOINT_S", "FlightLog", "FlightLogError", "FlightLogWriter",
           "LOG_SUFFIX", "read_flight_log"]
