"""MAVLink 2 message signing: the spec's scheme (https://mavlink.io/en/guide/message_signing.html)
with pymavlink's implementation (``MAVLink.signing``), shared by the vehicle and the ground station.

* **Key** = SHA-256 of a passphrase (:func:`key_from_passphrase`), exactly as MAVProxy's
  ``signing key PASSPHRASE``, so MAVProxy talks to a signed vehicle with no other setup.
  The passphrase is read from a file (:func:`read_passphrase_file`): first line, surrounding
  whitespace stripped, one word of 1..1024 printable ASCII characters (what MAVProxy accepts).
* **Timestamp**: 10 µs units since 2015-01-01 00:00 UTC. Each side starts at
  ``max(wall clock, persisted + 1)``; the persisted state (:class:`SigningState`, a JSON
  file next to the key: ``<passphrase file>.signing-state.json``) holds our own timestamp
  and the last timestamp seen on every (link id, system, component) stream, so a packet
  recorded before a restart is still a replay after it. It is written at most once per
  ``save_interval_s`` of wall time and at close: packets accepted in the last interval
  before a *crash* (not a clean exit) are the only ones a restart could accept again.
* **Checking** (:class:`CheckedMAVLink`, a pymavlink ``MAVLink`` parser): the signature is
  verified *before* the stream timestamp is updated (pymavlink's own ``check_signature``
  records the timestamp first, so a forged packet with a far-future timestamp would lock
  the real sender out). A rejected packet is counted by reason: ``unsigned``,
  ``bad_signature``, ``replay`` (timestamp not newer than the last one of its stream, or a
  new stream more than 60 s behind our clock, the spec's rule). Only the messages the spec
  lets through unsigned pass without a signature: RADIO_STATUS (:data:`ALLOWED_UNSIGNED`).

Everything a :func:`configure_signing`'d encoder sends is signed (``sign_outgoing``).
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from foldquad_core.mavlink2 import mavlink2

#: Unix time of the signing epoch (2015-01-01 00:00:00 UTC), s.
SIGNING_EPOCH_UNIX_S = 1420070400
#: Messages accepted without a signature (the spec: a radio's own RADIO_STATUS).
ALLOWED_UNSIGNED = frozenset({mavlink2.MAVLINK_MSG_ID_RADIO_STATUS})
#: A new stream may start this far behind our timestamp (the spec: one minute), 10 µs units.
NEW_STREAM_TOLERANCE = 60 * 100_000
#: Longest passphrase accepted from a file, characters.
MAX_PASSPHRASE_LENGTH = 1024
#: Most streams remembered (the oldest by last timestamp are forgotten beyond this).
MAX_STREAMS = 256


class SigningError(ValueError):
    """A passphrase file that cannot be used (the message names the file and why)."""


def key_from_passphrase(passphrase: str) -> bytes:
    """32-byte signing key = SHA-256(passphrase, UTF-8), as MAVProxy's ``signing key``."""
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def read_passphrase_file(path: str | Path) -> str:
    """The passphrase in ``path`` (first line, stripped).

    Raises
    ------
    SigningError
        Unreadable file, empty or over-long passphrase.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise SigningError(f"signing passphrase file {p}: cannot read it ({exc})") from None
    lines = text.splitlines()
    phrase = lines[0].strip() if lines else ""
    if not phrase:
        raise SigningError(f"signing passphrase file {p}: the first line is empty (need 1..{MAX_PASSPHRASE_LENGTH} "
                           "characters)")
    if not phrase.isascii() or not phrase.isprintable() or any(c.isspace() for c in phrase):
        raise SigningError(f"signing passphrase file {p}: the passphrase must be one word of printable ASCII "
                           "(MAVProxy's 'signing key PASSPHRASE' takes one ASCII word)")
    if len(phrase) > MAX_PASSPHRASE_LENGTH:
        raise SigningError(f"signing passphrase file {p}: passphrase of {len(phrase)} characters is longer than "
                           f"{MAX_PASSPHRASE_LENGTH}")
    return phrase


def signing_timestamp_now(unix_s: float | None = None) -> int:
    """The signing clock now: 10 µs units since 2015-01-01 UTC."""
    t = time.time() if unix_s is None else unix_s
    return max(0, int((t - SIGNING_EPOCH_UNIX_S) * 100_000))


def state_path_for(passphrase_file: str | Path) -> Path:
    """Where the timestamps of a key are persisted: next to its passphrase file."""
    p = Path(passphrase_file)
    return p.with_name(p.name + ".signing-state.json")


@dataclass
class SigningCounters:
    """Packets rejected by the signature check, by reason, and accepted ones."""

    accepted_signed: int = 0
    accepted_unsigned_allowed: int = 0
    unsigned: int = 0
    bad_signature: int = 0
    replay: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


@dataclass
class SigningState:
    """One key's signing state, shared by every encoder and parser of a process.

    Attributes
    ----------
    key : bytes
        32-byte secret.
    state_file : Path or None
        Persisted timestamps (None: in memory only, e.g. ``foldquad run``'s per-run key).
    timestamp : int
        Our signing clock (10 µs units since 2015): the start value of new encoders.
    streams : dict
        (link id, system, component) → last accepted timestamp (shared by all parsers).
    """

    key: bytes
    state_file: Path | None = None
    timestamp: int = 0
    streams: dict = field(default_factory=dict)
    counters: SigningCounters = field(default_factory=SigningCounters)
    save_interval_s: float = 1.0
    load_error: str = ""
    _signings: list = field(default_factory=list)
    _last_save_s: float = 0.0
    _saved_timestamp: int = -1

    @classmethod
    def from_passphrase_file(cls, path: str | Path, *, persist: bool = True,
                             now_unix_s: float | None = None) -> "SigningState":
        """Key from the file; timestamps from its state file (an unreadable state file is ignored
        and said in :attr:`load_error`)."""
        st = cls(key_from_passphrase(read_passphrase_file(path)), state_path_for(path) if persist else None)
        persisted = -1
        if st.state_file is not None and st.state_file.exists():
            try:
                data = json.loads(st.state_file.read_text())
                persisted = int(data["timestamp"])
                for link_id, sysid, compid, ts in data.get("streams", []):
                    st.streams[(int(link_id), int(sysid), int(compid))] = int(ts)
            except (OSError, ValueError, KeyError, TypeError) as exc:
                st.load_error = f"{st.state_file}: ignored ({exc})"
        st.timestamp = max(signing_timestamp_now(now_unix_s), persisted + 1)
        return st

    @classmethod
    def from_key(cls, key: bytes, now_unix_s: float | None = None) -> "SigningState":
        if len(key) != 32:
            raise SigningError(f"signing key must be 32 bytes (got {len(key)})")
        return cls(bytes(key), None, signing_timestamp_now(now_unix_s))

    # -- wiring into pymavlink ---------------------------------------------------------
    def attach(self, mav: Any, *, link_id: int = 0, sign_outgoing: bool = True) -> None:
        """Give a pymavlink ``MAVLink`` (encoder and/or parser) this key, the shared stream table and
        the unsigned-message policy."""
        s = mavlink2.MAVLinkSigning()
        s.secret_key = self.key
        s.timestamp = self.timestamp
        s.link_id = int(link_id) & 0xFF
        s.sign_outgoing = sign_outgoing
        s.stream_timestamps = self.streams
        s.allow_unsigned_callback = self._allow_unsigned
        mav.signing = s
        self._signings.append(s)

    def _allow_unsigned(self, mav: Any, msg_id: int) -> bool:
        reason = getattr(mav, "signature_reject_reason", None)
        if reason is not None:
            mav.signature_reject_reason = None
            setattr(self.counters, reason, getattr(self.counters, reason) + 1)
            return False
        if msg_id in ALLOWED_UNSIGNED:
            self.counters.accepted_unsigned_allowed += 1
            return True
        self.counters.unsigned += 1
        return False

    def change_key(self, key: bytes, initial_timestamp: int) -> None:
        """SETUP_SIGNING: a new key for every attached encoder/parser; the clock never goes back."""
        self.key = bytes(key)
        self.timestamp = max(self.current_timestamp(), int(initial_timestamp))
        self.streams.clear()
        for s in self._signings:
            s.secret_key = self.key
            s.timestamp = max(s.timestamp, self.timestamp)

    def current_timestamp(self) -> int:
        return max([self.timestamp] + [s.timestamp for s in self._signings])

    def advance_clock(self, now_unix_s: float | None = None) -> int:
        """Bring our timestamp up to the clock (call often; returns it).

        pymavlink only adds 1 (10 µs) per packet signed, so alone our timestamp falls behind
        the clock by almost the whole uptime (measured: 179.5 s after a 3-minute flight,
        17 500 packets). A receiver meeting a new stream rejects it as a replay when it is
        more than one minute behind its own timestamp (the spec; pymavlink and
        :class:`CheckedMAVLink` both), so a ground station that connected a minute after the
        vehicle started heard nothing. The spec asks for a timestamp that follows the clock
        and never goes back: max(clock, last + 0).
        """
        ts = max(self.current_timestamp(), signing_timestamp_now(now_unix_s))
        self.timestamp = ts
        for s in self._signings:
            if s.timestamp < ts:
                s.timestamp = ts
        return ts

    # -- persistence ---------------------------------------------------------------------
    def maybe_save(self, wall_s: float) -> None:
        """Write the state file if due (at most once per ``save_interval_s``)."""
        if self.state_file is not None and wall_s - self._last_save_s >= self.save_interval_s:
            self.save()
            self._last_save_s = wall_s

    def save(self) -> None:
        """Write our timestamp and the stream table (atomically: temp file + rename, mode 0600)."""
        if self.state_file is None:
            return
        ts = self.current_timestamp()
        self._prune()
        if ts == self._saved_timestamp and not self.streams:
            return
        data = {"timestamp": ts, "streams": [[k[0], k[1], k[2], v] for k, v in self.streams.items()]}
        tmp = self.state_file.with_name(self.state_file.name + ".tmp")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as f:
            json.dump(data, f)
        os.replace(tmp, self.state_file)
        self._saved_timestamp = ts

    def _prune(self) -> None:
        if len(self.streams) > MAX_STREAMS:
            keep = sorted(self.streams.items(), key=lambda kv: kv[1])[-MAX_STREAMS:]
            self.streams.clear()
            self.streams.update(keep)


class CheckedMAVLink(mavlink2.MAVLink):
    """pymavlink's parser with the signature verified before the stream timestamp is recorded.

    The reason of the last rejection is left in :attr:`signature_reject_reason` for the
    :class:`SigningState` callback (``bad_signature`` or ``replay``).
    """

    signature_reject_reason: str | None = None

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:  # noqa: N803
        sig = self.signing
        h = hashlib.sha256()
        h.update(sig.secret_key)
        h.update(msgbuf[:-6])
        if not hmac.compare_digest(h.digest()[:6], bytes(msgbuf[-6:])):
            self.signature_reject_reason = "bad_signature"
            return False
        tlow, thigh = self.mav_sign_unpacker.unpack(msgbuf[-12:-6])
        timestamp = tlow + (thigh << 32)
        stream_key = (msgbuf[-13], srcSystem, srcComponent)
        last = sig.stream_timestamps.get(stream_key)
        if (last is not None and timestamp <= last) or (last is None and timestamp + NEW_STREAM_TOLERANCE
                                                        < sig.timestamp):
            self.signature_reject_reason = "replay"
            return False
        sig.stream_timestamps[stream_key] = timestamp
        sig.timestamp = max(sig.timestamp, timestamp)
        return True


def is_loopback_host(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 and ``localhost`` (a bind that only this machine can reach)."""
    import ipaddress
    h = host.strip().strip("[]")
    if h.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(h).is_loopback
    except ValueError:
        return False


__all__ = ["ALLOWED_UNSIGNED", "CheckedMAVLink", "SIGNING_EPOCH_UNIX_S", "SigningCounters", "SigningError",
           "SigningState", "is_loopback_host", "key_from_passphrase", "read_passphrase_file",
           "signing_timestamp_now", "state_path_for"]
