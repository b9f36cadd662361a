"""Arrow IPC *stream* messages written with numpy alone (the flight logs' writer side).

The vehicle processes stream their logs as Arrow IPC (``foldquad_core/flight_log.py``), but
importing pyarrow costs each of them ~30 MB of peak RSS (of 80–100) for what amounts to a
schema and, once a second, one record batch of float64 and string columns. This module
encodes exactly those messages — the FlatBuffers metadata of the Arrow columnar format
(``Schema.fbs``/``Message.fbs``, metadata version V5, little-endian) and the 8-byte-aligned
body — so the processes never import pyarrow; readers (``read_flight_log``, the log merge,
notebooks) still use pyarrow, which checks every message it reads.
``tests/test_flight_log.py`` holds these bytes to pyarrow's own writer: the same schema,
metadata, columns and nulls read back.

Only what the logs use: float64 and utf8 columns, nullable, no dictionaries, no compression.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

import numpy as np

CONTINUATION = b"\xff\xff\xff\xff"
#: The end-of-stream marker: a continuation and a zero metadata length.
END_OF_STREAM = CONTINUATION + b"\x00\x00\x00\x00"

_METADATA_V5 = 4
_HEADER_SCHEMA, _HEADER_RECORD_BATCH = 1, 3
_TYPE_FLOATING_POINT, _TYPE_UTF8 = 3, 5
_PRECISION_DOUBLE = 2
FLOAT64, UTF8 = "float64", "utf8"


# -- a forward-only FlatBuffers builder ----------------------------------------------------
# FlatBuffers offsets (uoffset) point forward: a table is written first with its children's
# offsets left blank, the children after it, then the blanks are patched. Each table's
# vtable sits just before the table. Scalars are aligned to their size relative to the
# buffer's start (the Arrow reader verifies that).
class _Table:
    """Fields in schema order: ``(format, value)`` with format ``"b"``/``"B"``/``"h"``/``"q"``,
    ``"o"`` for a child object, or None for an absent field."""

    def __init__(self, *fields) -> None:
        self.fields = fields


class _String:
    def __init__(self, text: str | bytes) -> None:
        self.data = text.encode() if isinstance(text, str) else text


class _TableVector:
    def __init__(self, tables: Sequence[_Table]) -> None:
        self.tables = list(tables)


class _StructVector:
    """Structs of two int64 each (Arrow's FieldNode and Buffer), 8-byte aligned."""

    def __init__(self, pairs: Sequence[tuple[int, int]]) -> None:
        self.pairs = list(pairs)


_SIZE = {"b": 1, "B": 1, "h": 2, "q": 8, "o": 4}


class _Builder:
    def __init__(self) -> None:
        self.buf = bytearray()

    def _pad_to(self, align: int, extra: int = 0) -> None:
        """Pad so that ``len(buf) + extra`` is a multiple of ``align``."""
        while (len(self.buf) + extra) % align:
            self.buf.append(0)

    def _patch(self, at: int, target: int) -> None:
        struct.pack_into("<I", self.buf, at, target - at)

    def write(self, obj) -> int:
        """Write ``obj`` (and everything below it); return its position."""
        if isinstance(obj, _String):
            self._pad_to(4)
            pos = len(self.buf)
            self.buf += struct.pack("<I", len(obj.data)) + obj.data + b"\x00"
            return pos
        if isinstance(obj, _StructVector):
            self._pad_to(8, 4)   # the elements (after the length) 8-aligned
            pos = len(self.buf)
            self.buf += struct.pack("<I", len(obj.pairs))
            for a, b in obj.pairs:
                self.buf += struct.pack("<qq", a, b)
            return pos
        if isinstance(obj, _TableVector):
            self._pad_to(4)
            pos = len(self.buf)
            self.buf += struct.pack("<I", len(obj.tables))
            slots = [len(self.buf) + 4 * i for i in range(len(obj.tables))]
            self.buf += b"\x00" * (4 * len(obj.tables))
            for slot, t in zip(slots, obj.tables):
                self._patch(slot, self.write(t))
            return pos
        return self._write_table(obj)

    def _write_table(self, t: _Table) -> int:
        present = [(i, f) for i, f in enumerate(t.fields) if f is not None]
        # inside the table: the soffset to the vtable (4 bytes), then fields by size, largest
        # first; the table starts 8-aligned so that every field is aligned to its size
        layout: dict[int, int] = {}
        off = 4
        for size in (8, 4, 2, 1):
            for i, (fmt, _) in present:
                if _SIZE[fmt] == size:
                    off += (-off) % size
                    layout[i] = off
                    off += size
        table_size = off + (-off) % 4
        n_fields = len(t.fields)
        vt_size = 4 + 2 * n_fields
        self._pad_to(8, vt_size)
        vt_pos = len(self.buf)
        self.buf += struct.pack("<HH", vt_size, table_size)
        self.buf += b"".join(struct.pack("<H", layout.get(i, 0)) for i in range(n_fields))
        pos = len(self.buf)
        assert pos % 8 == 0
        body = bytearray(table_size)
        struct.pack_into("<i", body, 0, pos - vt_pos)
        children = []
        for i, (fmt, value) in present:
            if fmt == "o":
                children.append((pos + layout[i], value))
            else:
                struct.pack_into("<" + fmt, body, layout[i], value)
        self.buf += body
        for slot, child in children:
            self._patch(slot, self.write(child))
        return pos

    def finish(self, root: _Table) -> bytes:
        self.buf += b"\x00" * 4   # the root offset, patched below
        self._patch(0, self.write(root))
        return bytes(self.buf)


def _message(header_type: int, header: _Table, body_length: int) -> _Table:
    # Message: version, header_type, header, bodyLength, custom_metadata
    return _Table(("h", _METADATA_V5), ("B", header_type), ("o", header), ("q", body_length), None)


def _encapsulate(metadata: bytes, body: bytes = b"") -> bytes:
    """A message on the stream: continuation, padded metadata length, metadata, body."""
    pad = (-(8 + len(metadata))) % 8
    return CONTINUATION + struct.pack("<i", len(metadata) + pad) + metadata + b"\x00" * pad + body


# -- the two messages a log needs ---------------------------------------------------------
def schema_message(columns: Sequence[tuple[str, str]], metadata: dict[str, str] | None = None) -> bytes:
    """The stream's first message: ``columns`` as (name, ``"float64"`` | ``"utf8"``), nullable,
    and the schema's key/value metadata (strings)."""
    fields = []
    for name, kind in columns:
        if kind == FLOAT64:
            type_type, type_table = _TYPE_FLOATING_POINT, _Table(("h", _PRECISION_DOUBLE))
        elif kind == UTF8:
            type_type, type_table = _TYPE_UTF8, _Table()
        else:
            raise ValueError(f"column {name!r}: type {kind!r} is not {FLOAT64!r} or {UTF8!r}")
        # Field: name, nullable, type_type, type, dictionary, children, custom_metadata
        fields.append(_Table(("o", _String(name)), ("b", 1), ("B", type_type), ("o", type_table), None,
                             ("o", _TableVector([])), None))
    kvs = [_Table(("o", _String(k)), ("o", _String(v))) for k, v in (metadata or {}).items()]
    # Schema: endianness (Little = 0, the default), fields, custom_metadata, features
    schema = _Table(None, ("o", _TableVector(fields)), ("o", _TableVector(kvs)) if kvs else None, None)
    return _encapsulate(_Builder().finish(_message(_HEADER_SCHEMA, schema, 0)))


def _padded(data: bytes) -> bytes:
    return data + b"\x00" * ((-len(data)) % 8)


def record_batch_message(n_rows: int, columns: Sequence[np.ndarray | list]) -> bytes:
    """One record batch: per column a float64 array of ``n_rows`` (NaN is a value, not a null)
    or a list of ``n_rows`` ``str | None`` (None = null)."""
    nodes, buffers, body = [], [], bytearray()

    def add(data: bytes) -> None:
        buffers.append((len(body), len(data)))
        body.extend(_padded(data))

    for col in columns:
        if isinstance(col, np.ndarray):
            values = np.ascontiguousarray(col, dtype="<f8")
            if values.shape != (n_rows,):
                raise ValueError(f"a float64 column of shape {values.shape}, expected ({n_rows},)")
            nodes.append((n_rows, 0))
            add(b"")                       # no validity bitmap: no nulls
            add(values.tobytes())
        else:
            if len(col) != n_rows:
                raise ValueError(f"a string column of {len(col)} values, expected {n_rows}")
            valid = [v is not None for v in col]
            nulls = n_rows - sum(valid)
            encoded = [b"" if v is None else v.encode() for v in col]
            offsets = np.zeros(n_rows + 1, dtype="<i4")
            np.cumsum([len(e) for e in encoded], out=offsets[1:])
            nodes.append((n_rows, nulls))
            add(np.packbits(np.array(valid, dtype=bool), bitorder="little").tobytes() if nulls else b"")
            add(offsets.tobytes())
            add(b"".join(encoded))
    # RecordBatch: length, nodes, buffers, compression, variadicBufferCounts
    batch = _Table(("q", n_rows), ("o", _StructVector(nodes)), ("o", _StructVector(buffers)), None, None)
    return _encapsulate(_Builder().finish(_message(_HEADER_RECORD_BATCH, batch, len(body))), bytes(body))


__all__ = ["END_OF_STREAM", "FLOAT64", "UTF8", "record_batch_message", "schema_message"]
