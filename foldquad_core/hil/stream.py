"""Fast MAVLink 2 framing over a TCP socket, with counters for everything dropped.

Two layers:

* :class:`MavlinkFramer` — bytes ↔ pymavlink message objects, no I/O. Own framing
  (``bytearray.find`` of the 0xFD start marker, CRC-16/MCRF4XX with ``fastcrc``) and
  an encode/decode that uses pymavlink's per-message ``struct`` layouts directly. It
  produces the same bytes and the same message objects as pymavlink's
  ``MAVLink.send``/``parse_buffer`` at about a third of the cost (measured in
  ``docs/mavlink.md``), and — unlike pymavlink — re-synchronises one byte after a bad
  frame, so a corrupt length byte cannot swallow the good packets behind it.
  For the few per-tick HIL messages a vehicle process names (``records``), it can skip the
  message object altogether: a :class:`WireRecord` is the unpacked payload itself, which
  the codec's decoders read by field position (:func:`wire_layout`).
* :class:`MavlinkStream` — a framer on a non-blocking TCP socket: ``send(*msgs)`` in one
  ``send`` call, ``recv_messages(timeout_s)`` select-based. Plus the connection helpers
  :func:`listen`, :func:`accept` and :func:`connect_with_retry`.

Only MAVLink 2 is spoken (0xFE v1 frames are skipped as garbage). Signed frames are
accepted with their signature skipped unverified: the HIL link is loopback-only.
"""

from __future__ import annotations

import errno
import os
import select
import socket
import struct
import time
from collections.abc import Callable, Collection, Iterable
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import fastcrc

from foldquad_core.mavlink2 import mavlink2

#: TCP port of instance 0 of the HIL link (PX4 simulator convention: 4560 + instance).
HIL_BASE_PORT = 4560
#: Bytes read per receive call (the framer takes them as they come).
_RECV_SIZE = 65536
#: How long an end that has said goodbye (or heard the peer's) waits, closing, for the peer's
#: EOF (:meth:`MavlinkStream.close`), s: both vehicle processes close within ms when both are
#: there; the bound is for a peer that is stopped or hung.
GOODBYE_DRAIN_S = 1.0
#: A receive spin's turn (yield + poll) that took longer than this, s, lost the CPU to another
#: process: the wait stops spinning and sleeps in ``select`` (:meth:`MavlinkStream.recv_messages`).
#: An uncontended turn takes ~1.5–2.5 µs here (sched_yield returns at once on an otherwise idle CPU);
#: a time slice handed to another process is milliseconds. It was 30 µs: on this quiet VM 540-1400
#: of a 60 s hover's 6 000 SITL waits then had a longer turn and slept in select, whose wake-up
#: costs ~100 µs; at 100 µs 4-13 do (``link.spin_yields_lost`` in ``sitl_summary.json`` of
#: ``foldquad run --scenario hover --duration-s 60 --speed max``). ``foldquad bench run --pairs 3``,
#: fresh clones of the code before and after, alternated (2026-12-25 03:16-03:17, issue 19):
#: lockstep / in process 0.68, 0.72 before, 0.75, 0.77 after.
SPIN_YIELD_LOST_S = 100e-6

_STX_V2 = 0xFD
_HEADER_LEN = 10  # STX len incompat compat seq sysid compid msgid[3]
_CRC_LEN = 2
_SIGNATURE_LEN = 13
_IFLAG_SIGNED = 0x01
_HEADER_TAIL = struct.Struct("<BBBBBBHB")   # the header after STX: what the CRC covers
_STX_V2_BYTE = bytes((0xFD,))
_CRC = struct.Struct("<H")
_crc16 = fastcrc.crc16.mcrf4xx
_CRC_INIT = 0xFFFF


def hil_port(instance: int) -> int:
    """TCP port of the HIL link of simulator ``instance`` (4560 + instance)."""
    if instance < 0:
        raise ValueError(f"instance must be >= 0, got {instance}")
    return HIL_BASE_PORT + instance


class LinkClosedError(ConnectionError):
    """The peer closed the connection (or it broke) and no message is left to return."""


@dataclass(frozen=True)
class _MsgSpec:
    """Wire layout of one message id, precomputed from pymavlink's generated class."""

    cls: type
    crc_extra: bytes          # one byte, fed to the CRC after the payload
    size: int                 # full (untruncated) payload length, bytes
    unpacker: struct.Struct
    # unpacked wire tuple -> constructor arguments (fieldnames order, arrays as lists)
    to_args: Callable[[tuple], tuple]
    # message -> flat wire-order values; None for messages with char[] fields, which
    # are packed by pymavlink itself (it keeps the raw bytes of strings privately)
    to_wire: Callable[[Any], tuple] | None
    # (unpacked wire tuple, header, payload, msgbuf, crc) -> the decoded message: the attributes
    # ``cls(*to_args(t))`` and then pymavlink's decode bookkeeping leave, assigned in the same
    # order, without the base __init__'s throw-away header and buffer (tests/test_mavlink_stream.py
    # checks every message of the dialect against that path)
    # None for messages with char[] fields, whose __init__ also keeps the raw bytes and decodes them
    make: Callable[[tuple, Any, bytes, bytearray, int], Any] | None
    # the constructor's arguments (all of them, fieldnames order, arrays as sequences) -> flat
    # wire-order values: what ``to_wire(cls(*args))`` gives, without building the message
    # (:meth:`MavlinkFramer.encode_args`); None for messages with char[] fields
    args_to_wire: Callable[[tuple], tuple] | None = None


def _build_spec(cls: type) -> _MsgSpec:
    # Like pymavlink, generate one small accessor per message from its field lists: a
    # generic per-field loop costs about 3x more per message (measured, docs/mavlink.md).
    start: dict[str, tuple[int, int]] = {}
    pos = 0
    for name, length in zip(cls.ordered_fieldnames, cls.lengths):
        start[name] = (pos, length)
        pos += length
    has_char = any(t == "char" for t in cls.fieldtypes)
    args = []
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes):
        k, length = start[name]
        if ftype == "char":
            args.append(f"t[{k}].rstrip(b'\\x00')")
        elif length > 1:
            args.append(f"list(t[{k}:{k + length}])")
        else:
            args.append(f"t[{k}]")
    to_args = eval(f"lambda t: ({', '.join(args)},)")  # noqa: S307 (names from the dialect)
    make = None
    if not has_char:
        # the generated __init__ of a message without char[] fields only assigns:
        # MAVLink_message.__init__'s ten attributes, then _fieldnames, _instance_field,
        # _instance_offset, then the fields in fieldnames order
        body = "".join(f"    m.{name} = {arg}\n" for name, arg in zip(cls.fieldnames, args))
        namespace = {"cls": cls, "new": object.__new__}
        exec(  # noqa: S102 (names from the dialect)
            "def make(t, header, payload, msgbuf, crc):\n"
            "    m = new(cls)\n"
            "    m._header = header\n    m._payload = payload\n    m._msgbuf = msgbuf\n    m._crc = crc\n"
            "    m._fieldnames = cls.fieldnames\n    m._type = cls.msgname\n    m._signed = False\n"
            "    m._link_id = None\n    m._instances = None\n    m._instance_field = cls.instance_field\n"
            "    m._instance_offset = cls.instance_offset\n" + body + "    return m\n", namespace)
        make = namespace["make"]
    to_wire = args_to_wire = None
    if not has_char:
        wire = [f"*m.{n}" if length > 1 else f"m.{n}"
                for n, length in zip(cls.ordered_fieldnames, cls.lengths)]
        to_wire = eval(f"lambda m: ({', '.join(wire)},)")  # noqa: S307
        index = {name: k for k, name in enumerate(cls.fieldnames)}
        wire = [f"*a[{index[n]}]" if length > 1 else f"a[{index[n]}]"
                for n, length in zip(cls.ordered_fieldnames, cls.lengths)]
        args_to_wire = eval(f"lambda a: ({', '.join(wire)},)")  # noqa: S307
    return _MsgSpec(cls=cls, crc_extra=bytes((cls.crc_extra,)), size=cls.unpacker.size,
                    unpacker=cls.unpacker, to_args=to_args, to_wire=to_wire, make=make,
                    args_to_wire=args_to_wire)


class WireRecord(tuple):
    """A decoded message as its unpacked payload: the values in wire order (pymavlink's
    ``ordered_fieldnames``, each array flattened in place), a truncated payload's stripped
    trailing zeros restored. One subclass per message id (:func:`wire_record_class`) carries
    ``id`` and ``msgname`` as the message classes do, so ``type(m).id`` dispatches both.

    What :class:`MavlinkFramer` returns, instead of the pymavlink message, for the ids it was
    given as ``records``: for those no message object, header or buffer copies are built
    (~1 µs a message). The codec's decoders take either (:func:`wire_layout` gives the field
    positions); tests/test_mavlink_stream.py checks that both give the same values and errors."""

    __slots__ = ()
    id: int = -1
    msgname: str = ""


def wire_layout(cls: type) -> dict[str, int | slice]:
    """Field name → its position in the :class:`WireRecord` of message class ``cls``: an index
    for a scalar, a slice for an array."""
    out: dict[str, int | slice] = {}
    pos = 0
    for name, length in zip(cls.ordered_fieldnames, cls.lengths):
        out[name] = pos if length == 1 else slice(pos, pos + length)
        pos += length
    return out


_RECORD_CLASSES: dict[int, type] = {}


def wire_record_class(msg_id: int) -> type:
    """The :class:`WireRecord` subclass of message id ``msg_id`` (one per id, made on first use).

    Raises
    ------
    KeyError
        ``msg_id`` is not a message of the dialect.
    """
    cls = _RECORD_CLASSES.get(msg_id)
    if cls is None:
        mcls = mavlink2.mavlink_map[msg_id]
        if any(t == "char" for t in mcls.fieldtypes):
            raise ValueError(f"{mcls.msgname} has char[] fields: not decoded to a WireRecord")
        cls = _RECORD_CLASSES[msg_id] = type(f"{mcls.msgname}_record", (WireRecord,),
                                             {"__slots__": (), "id": mcls.id, "msgname": mcls.msgname})
    return cls


class _SpecTable(dict):
    """Message id → :class:`_MsgSpec`, each built on its first use.

    The common dialect has ~210 messages; a vehicle process exchanges about a dozen, and
    generating every accessor at import cost ~25 ms of each process's start-up (~40 ms at
    load 4, ``python -X importtime``). Hot paths call ``dict.get`` and fall back to
    :meth:`lookup` only on a miss (a message not seen yet, or an id that is not in the dialect).
    """

    def lookup(self, msg_id: Any) -> _MsgSpec | None:
        """The spec of ``msg_id``, built now if it is a message of the dialect; None if it is not."""
        spec = dict.get(self, msg_id)
        if spec is None:
            cls = mavlink2.mavlink_map.get(msg_id)
            if cls is None:
                return None
            spec = self[msg_id] = _build_spec(cls)
        return spec

    def __missing__(self, msg_id: Any) -> _MsgSpec:
        spec = self.lookup(msg_id)
        if spec is None:
            raise KeyError(msg_id)
        return spec

    def complete(self) -> MappingProxyType:
        """Every message of the dialect, built (tests walk the whole dialect), read-only."""
        for msg_id in mavlink2.mavlink_map:
            self.lookup(msg_id)
        return MappingProxyType(self)


#: msg id → layout, for the messages of the common dialect (filled on first use).
_SPECS = _SpecTable()
_MAVLINK_HEADER = mavlink2.MAVLink_header


@dataclass(frozen=True)
class LinkStats:
    """Counters of one link (snapshot).

    Attributes
    ----------
    messages_received, messages_sent : int
        Good frames decoded (including ``unexpected_type`` ones) / frames encoded.
    bytes_received, bytes_sent : int
        Raw byte counts.
    bytes_skipped : int
        Bytes that were not part of a good frame: line garbage, bad frames, truncated
        frames, MAVLink 1 frames.
    crc_errors : int
        Frames with a plausible header whose CRC failed (and that were not truncated).
    truncated : int
        Frames cut short: a good frame starts inside their claimed length, or the stream
        ended in the middle of one.
    unexpected_type : int
        Good frames of a message id outside ``expected_msg_ids``; dropped.
    """

    messages_received: int = 0
    messages_sent: int = 0
    bytes_received: int = 0
    bytes_sent: int = 0
    bytes_skipped: int = 0
    crc_errors: int = 0
    truncated: int = 0
    unexpected_type: int = 0


class MavlinkFramer:
    """MAVLink 2 encoder/decoder for one byte stream (no I/O, not thread-safe).

    Parameters
    ----------
    src_system, src_component : int
        Ids written into every encoded frame.
    expected_msg_ids : collection of int, optional
        If given, decoded messages of other ids are counted as ``unexpected_type`` and
        dropped.
    records : collection of int, optional
        Message ids returned as :class:`WireRecord` (the unpacked payload) instead of
        pymavlink message objects; none may have char[] fields.
    """

    def __init__(self, src_system: int = 1, src_component: int = 1,
                 expected_msg_ids: Collection[int] | None = None, records: Collection[int] | None = None) -> None:
        if not (0 <= src_system <= 255 and 0 <= src_component <= 255):
            raise ValueError(f"system/component ids must be 0..255, got {src_system}/{src_component}")
        self.src_system = src_system
        self.src_component = src_component
        self.expected_msg_ids = None if expected_msg_ids is None else frozenset(expected_msg_ids)
        # id -> its WireRecord class (raises for an id not in the dialect or with char[] fields)
        self._records: dict[int, type] = {int(i): wire_record_class(int(i)) for i in (records or ())}
        self._seq = 0
        # pymavlink's own packer, only for messages with char[] fields (never on the HIL link)
        self._pymav = mavlink2.MAVLink(None, src_system, src_component)
        self._buf = bytearray()
        self._offset = 0                  # stream offset of self._buf[0]
        self._pending_bad_end: int | None = None  # stream offset where a failed frame claimed to end
        self.messages_received = 0
        self.messages_sent = 0
        self.bytes_received = 0
        self.bytes_sent = 0
        self.bytes_skipped = 0
        self.crc_errors = 0
        self.truncated = 0
        self.unexpected_type = 0

    # -- encoding --------------------------------------------------------------------
    def encode(self, msg: Any) -> bytes:
        """One pymavlink message → one MAVLink 2 frame (next sequence number).

        Byte-identical to pymavlink's ``msg.pack(mav)`` (trailing zero bytes of the
        payload stripped, as MAVLink 2 allows).
        """
        # type(msg).id, not msg.id: HIL_SENSOR has a payload field called ``id``
        msg_id = getattr(type(msg), "id", None)
        spec = _SPECS.get(msg_id)
        if spec is None:
            spec = _SPECS.lookup(msg_id)
        if spec is None or type(msg) is not spec.cls:
            raise TypeError(f"not a message of the common dialect: {msg!r}")
        if spec.to_wire is None:
            self._pymav.seq = self._seq
            frame = msg.pack(self._pymav)
            self._seq = (self._seq + 1) & 0xFF
            self.messages_sent += 1
            self.bytes_sent += len(frame)
            return frame
        return self._frame(spec, spec.to_wire(msg))

    def encode_args(self, msg_id: int, args: tuple) -> bytes:
        """The frame of the message ``cls(*args)`` of id ``msg_id`` without building it.

        ``args``: every constructor argument, in the class's ``fieldnames`` order (arrays as
        sequences), as the codec's ``*_args`` builders return them; the same bytes as
        ``encode(cls(*args))`` (tests/test_mavlink_stream.py checks the whole dialect).
        """
        spec = _SPECS.get(msg_id)
        if spec is None:
            spec = _SPECS.lookup(msg_id)
            if spec is None:
                raise TypeError(f"not a message id of the common dialect: {msg_id!r}")
        if spec.args_to_wire is None or len(args) != len(spec.cls.fieldnames):
            return self.encode(spec.cls(*args))
        return self._frame(spec, spec.args_to_wire(args))

    def _frame(self, spec: _MsgSpec, wire: tuple) -> bytes:
        payload = spec.unpacker.pack(*wire).rstrip(b"\x00") or b"\x00"
        msg_id = spec.cls.id
        tail = _HEADER_TAIL.pack(len(payload), 0, 0, self._seq, self.src_system, self.src_component,
                                 msg_id & 0xFFFF, msg_id >> 16)
        crc = _crc16(spec.crc_extra, _crc16(payload, _crc16(tail, _CRC_INIT)))
        self._seq = (self._seq + 1) & 0xFF
        self.messages_sent += 1
        frame = b"".join((_STX_V2_BYTE, tail, payload, _CRC.pack(crc)))
        self.bytes_sent += len(frame)
        return frame

    def encode_many(self, msgs: Iterable[Any]) -> bytes:
        """Concatenated frames of ``msgs`` (for one ``send`` per tick).

        An item is a message, or a ``(msg_id, args)`` pair encoded by :meth:`encode_args`.
        """
        encode, encode_args = self.encode, self.encode_args
        return b"".join([encode_args(*m) if type(m) is tuple else encode(m) for m in msgs])

    # -- decoding --------------------------------------------------------------------
    def feed(self, data: bytes | bytearray | memoryview) -> list[Any]:
        """Append received bytes; return every complete good message, in order.

        Garbage, bad-CRC and truncated frames are skipped and counted; an incomplete
        frame at the end waits for more bytes.
        """
        self.bytes_received += len(data)
        self._buf += data
        return self._parse()

    def finish(self) -> None:
        """The stream ended: count what is left in the buffer and clear it."""
        buf = self._buf
        if buf:
            if buf[0] == _STX_V2 and self._plausible_length(buf, 0) is not None:
                # a frame was being received when the stream stopped
                self.truncated += 1
            self.bytes_skipped += len(buf)
            self._offset += len(buf)
            buf.clear()
        if self._pending_bad_end is not None:
            self.crc_errors += 1
            self._pending_bad_end = None

    def stats(self) -> LinkStats:
        """Snapshot of the counters."""
        return LinkStats(self.messages_received, self.messages_sent, self.bytes_received,
                         self.bytes_sent, self.bytes_skipped, self.crc_errors, self.truncated,
                         self.unexpected_type)

    @staticmethod
    def _plausible_length(buf: bytearray, i: int) -> int | None:
        """Frame length if the header at ``buf[i]`` (≥ 10 bytes present) can be real."""
        if len(buf) - i < _HEADER_LEN:
            return _HEADER_LEN + _CRC_LEN  # too short to judge: treat as plausible
        plen = buf[i + 1]
        incompat = buf[i + 2]
        spec = _SPECS.lookup(buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16))
        # MAVLink 2 strips trailing zeros but keeps >= 1 byte, and never exceeds the
        # message's full payload: both rule out most random 0xFD bytes at once
        if spec is None or incompat & ~_IFLAG_SIGNED or plen == 0 or plen > spec.size:
            return None
        return _HEADER_LEN + plen + _CRC_LEN + (_SIGNATURE_LEN if incompat & _IFLAG_SIGNED else 0)

    @staticmethod
    def _crc_ok(buf: bytearray, i: int, plen: int) -> bool:
        spec = _SPECS[buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16)]
        end = i + _HEADER_LEN + plen
        crc = _crc16(spec.crc_extra, _crc16(memoryview(buf)[i + 1:end], _CRC_INIT))
        return crc == buf[end] | (buf[end + 1] << 8)

    def _valid_frame_at(self, buf: bytearray, i: int) -> bool:
        flen = self._plausible_length(buf, i)
        return (flen is not None and len(buf) - i >= max(flen, _HEADER_LEN)
                and self._crc_ok(buf, i, buf[i + 1]))

    def _bad_frame(self, abs_start: int, flen: int) -> None:
        # A plausible header whose frame failed. Whether it was truncated or corrupted is
        # known only when the next good frame is found (inside or after its claimed span).
        pend = self._pending_bad_end
        if pend is not None and abs_start < pend:
            return  # a false start inside a frame already counted
        if pend is not None:
            self.crc_errors += 1
        self._pending_bad_end = abs_start + flen

    def _good_frame(self, abs_start: int) -> None:
        pend = self._pending_bad_end
        if pend is not None:
            if abs_start < pend:
                self.truncated += 1
            else:
                self.crc_errors += 1
            self._pending_bad_end = None

    def _parse(self) -> list[Any]:
        buf = self._buf
        n = len(buf)
        out: list[Any] = []
        specs_get = _SPECS.get
        specs_lookup = _SPECS.lookup
        crc16 = _crc16
        view = memoryview(buf)
        expected = self.expected_msg_ids
        records = self._records
        i = 0
        try:
            while i < n:
                j = buf.find(_STX_V2, i)
                if j < 0:
                    self.bytes_skipped += n - i
                    i = n
                    break
                if j > i:
                    self.bytes_skipped += j - i
                    i = j
                if n - i < _HEADER_LEN:
                    break  # wait for the rest of the header
                plen = buf[i + 1]
                incompat = buf[i + 2]
                msg_id = buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16)
                spec = specs_get(msg_id)
                if spec is None:
                    spec = specs_lookup(msg_id)   # first of its id (or not in the dialect)
                # MAVLink 2 strips trailing zeros but keeps >= 1 byte and never exceeds
                # the message's full payload: this rules out most random 0xFD bytes
                if spec is None or incompat & ~_IFLAG_SIGNED or plen == 0 or plen > spec.size:
                    self.bytes_skipped += 1
                    i += 1
                    continue
                flen = _HEADER_LEN + plen + _CRC_LEN + (_SIGNATURE_LEN if incompat else 0)
                if n - i < flen:
                    # Incomplete: either still arriving, or a corrupt length hides good
                    # frames already buffered behind it. In lockstep the sender waits for
                    # our reply, so waiting for bytes that never come would hang: look ahead.
                    k = buf.find(_STX_V2, i + 1)
                    while k >= 0 and not self._valid_frame_at(buf, k):
                        k = buf.find(_STX_V2, k + 1)
                    if k < 0:
                        break
                    self._bad_frame(self._offset + i, flen)
                    self.bytes_skipped += k - i
                    i = k
                    continue
                end = i + _HEADER_LEN + plen
                if crc16(spec.crc_extra, crc16(view[i + 1:end], _CRC_INIT)) != buf[end] | (buf[end + 1] << 8):
                    self._bad_frame(self._offset + i, flen)
                    self.bytes_skipped += 1
                    i += 1
                    continue
                if self._pending_bad_end is not None:
                    self._good_frame(self._offset + i)
                self.messages_received += 1
                if expected is not None and msg_id not in expected:
                    self.unexpected_type += 1   # counted, dropped: not worth decoding
                    i += flen
                    continue
                record = records.get(msg_id) if records else None
                if record is not None:
                    start = i + _HEADER_LEN
                    # a full payload unpacks in place; a truncated one (trailing zeros stripped) padded
                    out.append(record(spec.unpacker.unpack_from(buf, start) if plen == spec.size else
                                      spec.unpacker.unpack(bytes(buf[start:start + plen]) + bytes(spec.size - plen))))
                else:
                    out.append(self._decode(buf, i, plen, flen, spec, msg_id))
                i += flen
        finally:
            view.release()  # a live export would forbid resizing the bytearray
        if i:
            del buf[:i]
            self._offset += i
        return out

    @staticmethod
    def _decode(buf: bytearray, i: int, plen: int, flen: int, spec: _MsgSpec, msg_id: int) -> Any:
        if spec.make is None:
            return MavlinkFramer._decode_reference(buf, i, plen, flen, spec, msg_id)
        start = i + _HEADER_LEN
        crc_at = start + plen
        payload = bytes(buf[start:crc_at])
        # a full payload unpacks in place; a truncated one (trailing zeros stripped) padded
        t = (spec.unpacker.unpack_from(buf, start) if plen == spec.size
             else spec.unpacker.unpack(payload + bytes(spec.size - plen)))
        # the message with the bookkeeping pymavlink's MAVLink.decode leaves on it (a slice of a
        # bytearray is a new bytearray: the frame's own copy)
        return spec.make(t, _MAVLINK_HEADER(msg_id, buf[i + 2], buf[i + 3], plen, buf[i + 4], buf[i + 5], buf[i + 6]),
                         payload, buf[i:i + flen], buf[crc_at] | (buf[crc_at + 1] << 8))

    @staticmethod
    def _decode_reference(buf: bytearray, i: int, plen: int, flen: int, spec: _MsgSpec, msg_id: int) -> Any:
        """:meth:`_decode` through the message class's own ``__init__`` (what it is tested equal to)."""
        payload = bytes(buf[i + _HEADER_LEN:i + _HEADER_LEN + plen])
        padded = payload + bytes(spec.size - plen) if plen < spec.size else payload
        msg = spec.cls(*spec.to_args(spec.unpacker.unpack(padded)))
        msg._header = mavlink2.MAVLink_header(msg_id, buf[i + 2], buf[i + 3], plen, buf[i + 4], buf[i + 5], buf[i + 6])
        msg._msgbuf = bytearray(buf[i:i + flen])
        msg._payload = payload
        crc_at = i + _HEADER_LEN + plen
        msg._crc = buf[crc_at] | (buf[crc_at + 1] << 8)
        return msg


@dataclass(frozen=True)
class PreparedFrames:
    """Frames made by :meth:`MavlinkStream.prepare` and not written yet.

    Attributes
    ----------
    data : bytes
        The frames, concatenated.
    messages : int
        How many frames (sequence numbers) they hold.
    sent_after : int
        The framer's ``messages_sent`` right after them (nothing may be framed in between).
    """

    data: bytes
    messages: int
    sent_after: int


class MavlinkStream:
    """A :class:`MavlinkFramer` on a connected TCP socket (made non-blocking).

    Parameters
    ----------
    sock : socket.socket
        Connected stream socket; the stream owns it from now on.
    src_system, src_component : int
        Ids of this end.
    expected_msg_ids : collection of int, optional
        Message ids this end wants; others are counted and dropped.
    send_timeout_s : float
        How long :meth:`send` may wait for a full socket buffer before giving up
        (the peer has stopped reading): raises :class:`LinkClosedError`.
    spin_s : float
        :meth:`recv_messages` busy-polls this long before sleeping in ``select``. 0 (the
        default) never spins. In lockstep a spin longer than the peer's work per tick
        avoids the cross-CPU wake-up latency at the price of a busy CPU while waiting. A
        spin that loses the CPU to another process (one turn longer than
        :data:`SPIN_YIELD_LOST_S`) sleeps in ``select`` for the rest of that wait
        (counted in ``spin_yields_lost``).
    name : str
        Used in error messages.
    records : collection of int, optional
        Message ids received as :class:`WireRecord` (see :class:`MavlinkFramer`).
    """

    def __init__(self, sock: socket.socket, *, src_system: int = 1, src_component: int = 1,
                 expected_msg_ids: Collection[int] | None = None, send_timeout_s: float = 10.0,
                 spin_s: float = 0.0, name: str = "mavlink", records: Collection[int] | None = None) -> None:
        self._sock = sock
        self.name = name
        self.send_timeout_s = float(send_timeout_s)
        if not spin_s >= 0.0:
            raise ValueError(f"spin_s must be >= 0, got {spin_s!r}")
        self.spin_s = float(spin_s)
        self.framer = MavlinkFramer(src_system, src_component, expected_msg_ids, records)
        #: receive waits whose spin lost the CPU to another process and slept in select instead
        self.spin_yields_lost = 0
        self._rbuf = bytearray(_RECV_SIZE)
        self._rview = memoryview(self._rbuf)
        self.closed = False
        self._eof = False
        sock.setblocking(False)
        if sock.family in (socket.AF_INET, socket.AF_INET6):
            set_tcp_nodelay(sock)

    # -- sending ---------------------------------------------------------------------
    def send(self, *msgs: Any) -> int:
        """Encode ``msgs`` and write them with one ``send`` call (normally). Returns bytes.

        Raises
        ------
        LinkClosedError
            The peer is gone, or did not read for ``send_timeout_s``.
        """
        return self._write(self.framer.encode_many(msgs))

    def prepare(self, *msgs: Any) -> PreparedFrames:
        """The frames of ``msgs`` (as :meth:`send` would write them), framed now and written
        later by :meth:`send_prepared`: the SITL frames a tick's batch while the controller
        computes, so that only the write is left once the reply has come.

        The frames take their sequence numbers now, so the next thing this stream sends must be
        them (:meth:`send_prepared`), or they must be given back (:meth:`discard_prepared`):
        anything sent in between raises there (its sequence numbers would not follow on)."""
        framer = self.framer
        data = framer.encode_many(msgs)
        return PreparedFrames(data, len(msgs), framer.messages_sent)

    def send_prepared(self, prepared: PreparedFrames) -> int:
        """Write frames made by :meth:`prepare`, as :meth:`send` writes (raises the same). Returns bytes."""
        self._check_last(prepared, "send")
        return self._write(prepared.data)

    def discard_prepared(self, prepared: PreparedFrames) -> None:
        """Give back the sequence numbers (and the sent counters) of frames that will not be
        sent, so the stream's next frame follows on from the last one written."""
        self._check_last(prepared, "discard")
        f = self.framer
        f._seq = (f._seq - prepared.messages) & 0xFF
        f.messages_sent -= prepared.messages
        f.bytes_sent -= len(prepared.data)

    def _check_last(self, prepared: PreparedFrames, what: str) -> None:
        if self.framer.messages_sent != prepared.sent_after:
            raise RuntimeError(f"{self.name}: cannot {what} prepared frames: "
                               f"{self.framer.messages_sent - prepared.sent_after} message(s) were framed after them")

    def _write(self, frames: bytes) -> int:
        data = memoryview(frames)
        total = len(data)
        deadline: float | None = None
        while data:
            try:
                sent = self._sock.send(data)
                data = data[sent:]
                continue
            except BlockingIOError:
                pass
            except OSError as exc:  # EPIPE, ECONNRESET, EBADF …
                raise LinkClosedError(f"{self.name}: send failed: {exc}") from None
            now = time.monotonic()
            if deadline is None:
                deadline = now + self.send_timeout_s
            if now >= deadline:
                raise LinkClosedError(f"{self.name}: peer did not read for {self.send_timeout_s} s")
            select.select([], [self._sock], [], deadline - now)
        return total

    # -- receiving -------------------------------------------------------------------
    def _drain(self) -> list[Any]:
        out: list[Any] = []
        while not self._eof:
            try:
                # into the stream's own buffer: recv() would allocate 64 KiB per call, also for
                # each empty poll of a spin (~0.9 us a call here; the framer copies what it gets)
                n = self._sock.recv_into(self._rbuf)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                if exc.errno not in (errno.ECONNRESET, errno.ENOTCONN, errno.EPIPE, errno.EBADF):
                    raise
                n = 0
            if not n:
                self._eof = True
                self.framer.finish()
                break
            out.extend(self.framer.feed(self._rview[:n]))
            if n < _RECV_SIZE:
                break  # the kernel buffer is empty: save the EAGAIN round trip
        return out

    def recv_messages(self, timeout_s: float) -> list[Any]:
        """Messages received so far, waiting up to ``timeout_s`` (wall time) for at least one.

        Returns an empty list on timeout.

        Raises
        ------
        LinkClosedError
            The peer closed the connection and nothing is left to return.
        """
        if self._eof:
            raise LinkClosedError(f"{self.name}: connection closed by peer")
        out = self._drain()
        if out:
            return out
        if self._eof:
            raise LinkClosedError(f"{self.name}: connection closed by peer")
        if timeout_s <= 0.0:
            return out
        now = time.monotonic()
        deadline = now + timeout_s
        if self.spin_s > 0.0:
            # Busy-poll briefly before sleeping: waking a sleeping process on an idle
            # (virtual) CPU costs tens of µs per message in lockstep (docs/mavlink.md).
            # Each turn yields the CPU: on an idle core sched_yield returns at once (the fast
            # wake-up stays), but when another process is runnable on this core — the peer,
            # or a third process on a busy machine — it runs instead of being starved by
            # the spin (measured: a pure spin fell to x3-x10 real time under one extra load).
            # A yield that took longer than SPIN_YIELD_LOST_S means another process had this CPU:
            # the machine is busy, and the next yield may hand it away for a whole time slice
            # (ms) just as the reply lands, so the wait sleeps in select from then on instead,
            # where the reply's arrival wakes it at once (a sleeper is run first when woken).
            spin_end = min(deadline, now + self.spin_s)
            mono, yield_cpu, drain = time.monotonic, os.sched_yield, self._drain
            t = mono()
            while t < spin_end:
                yield_cpu()
                out = drain()
                if out:
                    return out
                if self._eof:
                    raise LinkClosedError(f"{self.name}: connection closed by peer")
                t_prev, t = t, mono()
                if t - t_prev > SPIN_YIELD_LOST_S:
                    self.spin_yields_lost += 1
                    break
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                return out
            readable, _, _ = select.select([self._sock], [], [], remaining)
            if not readable:
                return out
            out = self._drain()
            if out:
                return out
            if self._eof:
                raise LinkClosedError(f"{self.name}: connection closed by peer")

    # -- misc ------------------------------------------------------------------------
    def stats(self) -> LinkStats:
        """Snapshot of the link counters."""
        return self.framer.stats()

    def fileno(self) -> int:
        return self._sock.fileno()

    def close(self, drain_s: float = 0.0) -> None:
        """Close the connection (again: nothing).

        With ``drain_s`` > 0 (after a goodbye) it closes the way TCP needs when the peer may
        still be sending: the write side first (the peer gets everything sent, then EOF), then
        what the peer still sends is read and dropped until its EOF, for at most ``drain_s``.
        A socket closed with unread data in it is answered by the kernel with a reset, and a
        reset discards whatever the peer has not read yet: in real time, where neither end
        waits for the other, a controller a few ticks behind lost the SITL's goodbye that way
        (and exited 4, "closed the HIL link without the end-of-run heartbeat") while its
        replies sat unread at the SITL (tests/test_mavlink_stream.py shows the reset)."""
        if self.closed:
            return
        self.closed = True
        try:
            if drain_s > 0.0 and not self._eof:
                self._sock.shutdown(socket.SHUT_WR)
                deadline = time.monotonic() + drain_s
                while (remaining := deadline - time.monotonic()) > 0.0:
                    readable, _, _ = select.select([self._sock], [], [], remaining)
                    if not readable:
                        break
                    try:
                        if not self._sock.recv_into(self._rbuf):
                            break   # the peer's EOF: nothing unread is left, the close is clean
                    except (BlockingIOError, InterruptedError):
                        continue
        except OSError:
            pass   # reset or gone already: nothing left to protect
        finally:
            try:
                self._sock.close()
            except OSError:
                pass

    def __enter__(self) -> "MavlinkStream":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ======================================================================================
# Connection helpers
# ======================================================================================
def set_tcp_nodelay(sock: socket.socket) -> None:
    """Disable Nagle: a tick's burst must leave now, not after the peer's delayed ACK."""
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)


def listen(host: str, port: int, backlog: int = 1) -> socket.socket:
    """A listening TCP socket on ``host:port`` (SO_REUSEADDR, so a restart does not wait).

    Raises
    ------
    OSError
        The port is in use (message names host and port).
    """
    server = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM)
    try:
        server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        server.bind((host, port))
        server.listen(backlog)
    except OSError as exc:
        server.close()
        raise OSError(exc.errno, f"cannot listen on {host}:{port}: {exc.strerror}") from None
    return server


def accept(server: socket.socket, timeout_s: float) -> socket.socket:
    """Wait up to ``timeout_s`` for one client; return its socket (TCP_NODELAY set).

    Raises
    ------
    TimeoutError
        Nobody connected in time (message names the address).
    """
    readable, _, _ = select.select([server], [], [], max(0.0, timeout_s))
    if not readable:
        host, port = server.getsockname()[:2]
        raise TimeoutError(f"no client connected to {host}:{port} within {timeout_s} s")
    conn, _ = server.accept()
    conn.setblocking(True)
    set_tcp_nodelay(conn)
    return conn


def connect_with_retry(host: str, port: int, timeout_s: float, retry_interval_s: float = 0.05) -> socket.socket:
    """Connect to ``host:port``, retrying until ``timeout_s`` (the server may start later).

    Raises
    ------
    TimeoutError
        Still refused after ``timeout_s``; the message names the address and last error.
    """
    deadline = time.monotonic() + timeout_s
    last: OSError | None = None
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0.0:
            raise TimeoutError(f"could not connect to {host}:{port} within {timeout_s} s "
                               f"(last error: {last})")
        try:
            sock = socket.create_connection((host, port), timeout=min(1.0, max(remaining, 0.01)))
        except OSError as exc:
            last = exc
            time.sleep(min(retry_interval_s, max(0.0, deadline - time.monotonic())))
            continue
        sock.settimeout(None)
        set_tcp_nodelay(sock)
        return sock
