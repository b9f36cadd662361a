"""Emulated impairment of one direction of a ground-station link (pure, seeded, no sockets).

A :class:`LinkImpairment` sits between a sender and a socket: the sender ``push``-es each
datagram with the current time, and ``pop_due(now)`` returns the datagrams that have
arrived at the far end by ``now``, in arrival order. Time is whatever clock the caller
passes (seconds): the controller passes simulation time in lockstep (the ``time_usec`` of
HIL_SENSOR), so the same seed and the same packets give the same decisions and counters;
wall time in real time.

What happens to one datagram, in this order (a telemetry radio):

1. **Transmit queue and data-rate cap** (``baud`` > 0): the radio serialises at
   ``baud / 10`` bytes/s (8N1: 10 bits on the wire per byte) behind the bytes already
   queued; a datagram that would take the queue above ``queue_bytes`` is dropped
   (``dropped_queue``).
2. **Loss** (``loss``): lost after serialisation (it still used the air time).
3. **Latency** ``latency_ms`` ± ``jitter_ms``, uniform (netem's default distribution);
   each datagram draws its own delay, so jitter reorders. With probability ``reorder``
   a datagram skips the latency (netem's ``reorder``: it overtakes those in flight).
4. **Duplication** (``dup``): a delivered datagram arrives a second time, with its own
   delay draw.

Every datagram draws the same five uniforms from the generator whatever happens to it,
so changing one probability does not shift the random stream of the others.

Spec strings (``--gcs-impairment``) are ``key=value`` pairs separated by commas, e.g.
``loss=0.1,latency_ms=50,jitter_ms=20,dup=0.01,baud=57600``; see :func:`parse_impairment_spec`.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, fields

import numpy as np

from foldquad_core.config import Section

#: Bits on the wire per byte of a serial radio link (start + 8 data + stop).
BITS_PER_BYTE = 10


class ImpairmentSpecError(ValueError):
    """A bad impairment spec; ``key`` names the offending key."""

    def __init__(self, where: str, key: str, value: object, reason: str) -> None:
        self.key = key
        super().__init__(f"{where}: {key}={value}: {reason}")


@dataclass(frozen=True)
class ImpairmentSpec:
    """Impairment of one link direction (all zero = a perfect link).

    Attributes
    ----------
    loss : float
        Probability that a datagram is lost, [0, 1].
    latency_ms : float
        Mean one-way delay, ms, [0, 10 000].
    jitter_ms : float
        Half-width of the uniform delay spread, ms; at most ``latency_ms`` (no negative delay).
    dup : float
        Probability that a delivered datagram is delivered twice, [0, 1].
    reorder : float
        Probability that a datagram skips the latency, [0, 1]; needs ``latency_ms`` > 0.
    baud : float
        Data-rate cap, bit/s (0 = none), at 10 bits per byte.
    queue_bytes : int
        Transmit queue of the capped link, bytes (tail drop beyond).
    """

    loss: float = 0.0
    latency_ms: float = 0.0
    jitter_ms: float = 0.0
    dup: float = 0.0
    reorder: float = 0.0
    baud: float = 0.0
    queue_bytes: int = 4096

    def __post_init__(self) -> None:
        check_spec(self, "impairment")

    @property
    def active(self) -> bool:
        """True unless every impairment is off."""
        return bool(self.loss or self.latency_ms or self.dup or self.reorder or self.baud)

    @property
    def bytes_per_s(self) -> float | None:
        """Capped data rate, bytes/s (None: uncapped)."""
        return self.baud / BITS_PER_BYTE if self.baud > 0 else None

    def describe(self) -> str:
        """The spec as a ``key=value,...`` string (only the non-default keys; ``none`` for a perfect link)."""
        default = ImpairmentSpec()
        parts = [f"{f.name}={getattr(self, f.name):g}" for f in fields(self)
                 if getattr(self, f.name) != getattr(default, f.name)]
        return ",".join(parts) if parts else "none"


#: key → (type, min, max) of a spec value.
_LIMITS: dict[str, tuple[type, float, float]] = {
    "loss": (float, 0.0, 1.0), "latency_ms": (float, 0.0, 10_000.0), "jitter_ms": (float, 0.0, 10_000.0),
    "dup": (float, 0.0, 1.0), "reorder": (float, 0.0, 1.0), "baud": (float, 0.0, 1e9),
    "queue_bytes": (int, 64, 16 * 1024 * 1024),
}


def check_spec(spec: ImpairmentSpec, where: str) -> None:
    """Validate every field; raises :class:`ImpairmentSpecError` naming the first bad key."""
    for key, (typ, lo, hi) in _LIMITS.items():
        v = getattr(spec, key)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or (typ is int and not float(v).is_integer()):
            raise ImpairmentSpecError(where, key, v, f"expected {'an integer' if typ is int else 'a number'}")
        if not math.isfinite(v) or not lo <= v <= hi:
            raise ImpairmentSpecError(where, key, v, f"must be in [{lo:g}, {hi:g}]")
    if spec.jitter_ms > spec.latency_ms:
        raise ImpairmentSpecError(where, "jitter_ms", spec.jitter_ms,
                                  f"must be <= latency_ms ({spec.latency_ms:g}): delays are latency ± jitter")
    if spec.reorder > 0 and spec.latency_ms == 0:
        raise ImpairmentSpecError(where, "reorder", spec.reorder,
                                  "needs latency_ms > 0 (a reordered datagram skips the latency)")
    if 0 < spec.baud < 300:
        raise ImpairmentSpecError(where, "baud", spec.baud, "must be 0 (no cap) or >= 300 bit/s")


def parse_impairment_spec(text: str, where: str = "--gcs-impairment") -> ImpairmentSpec:
    """``loss=0.1,latency_ms=50,...`` → :class:`ImpairmentSpec` (``none`` or ``""`` = perfect link).

    Raises
    ------
    ImpairmentSpecError
        One line naming the key: unknown key, missing ``=``, a repeated key, not a number,
        out of range, or an inconsistent pair (jitter above latency, reorder without latency).
    """
    text = text.strip()
    if text in ("", "none"):
        return ImpairmentSpec()
    values: dict[str, float | int] = {}
    for part in text.split(","):
        part = part.strip()
        key, sep, raw = part.partition("=")
        key, raw = key.strip(), raw.strip()
        if not sep or not key:
            raise ImpairmentSpecError(where, key or part, raw, "expected key=value")
        if key not in _LIMITS:
            raise ImpairmentSpecError(where, key, raw, f"unknown key (known: {', '.join(_LIMITS)})")
        if key in values:
            raise ImpairmentSpecError(where, key, raw, "given twice")
        typ = _LIMITS[key][0]
        try:
            v = float(raw)
        except ValueError:
            raise ImpairmentSpecError(where, key, raw, "not a number") from None
        if typ is int:
            if not (math.isfinite(v) and v.is_integer()):
                raise ImpairmentSpecError(where, key, raw, "expected an integer")
            v = int(v)
        values[key] = v
    spec = ImpairmentSpec.__new__(ImpairmentSpec)
    for f in fields(ImpairmentSpec):
        object.__setattr__(spec, f.name, values.get(f.name, f.default))
    check_spec(spec, where)
    return spec


def impairment_from_section(sec: Section) -> ImpairmentSpec:
    """Read a YAML mapping with the spec's keys (all optional); raises ConfigError naming the key."""
    sec.check_known(tuple(_LIMITS))
    values: dict[str, float | int] = {}
    for key, (typ, lo, hi) in _LIMITS.items():
        default = getattr(ImpairmentSpec, key)
        values[key] = (sec.int(key, default, min=int(lo), max=int(hi)) if typ is int
                       else sec.float(key, default, min=lo, max=hi))
    try:
        return ImpairmentSpec(**values)
    except ImpairmentSpecError as exc:
        raise sec.error(exc.key, values[exc.key], str(exc).split(": ", 2)[-1]) from None


@dataclass(frozen=True)
class LinkImpairmentConfig:
    """The impairment of both directions of one link.

    Attributes
    ----------
    to_gcs : ImpairmentSpec
        Vehicle → ground station (telemetry, replies).
    from_gcs : ImpairmentSpec
        Ground station → vehicle (commands, mission items).
    """

    to_gcs: ImpairmentSpec = ImpairmentSpec()
    from_gcs: ImpairmentSpec = ImpairmentSpec()

    @property
    def active(self) -> bool:
        return self.to_gcs.active or self.from_gcs.active


#: Counter names of :class:`LinkImpairment` (all start at 0).
COUNTERS = ("offered", "delivered", "dropped_loss", "dropped_queue", "duplicated", "delayed", "reordered",
            "bytes_offered", "bytes_delivered")


class LinkImpairment:
    """One impaired link direction: a queue fed ``(datagram, now)``, emptied by ``pop_due(now)``.

    Parameters
    ----------
    spec : ImpairmentSpec
    rng : numpy.random.Generator
        The only source of randomness (seed it for reproducible runs).

    Attributes
    ----------
    counters : dict
        ``offered`` (pushed), ``delivered`` (popped, duplicates included), ``dropped_loss``,
        ``dropped_queue`` (transmit-queue overflow), ``duplicated`` (extra copies scheduled),
        ``delayed`` (delivered later than pushed), ``reordered`` (delivered after a datagram
        pushed later), ``bytes_offered``, ``bytes_delivered``.
    """

    def __init__(self, spec: ImpairmentSpec, rng: np.random.Generator) -> None:
        self.spec = spec
        self.rng = rng
        self._bps = spec.bytes_per_s
        self._tx_free_at = -math.inf      # the serialiser is idle from this time on
        self._heap: list[tuple[float, int, int, bytes, float, object]] = []   # (due, order, seq, data, pushed, meta)
        self._order = 0
        self._seq = 0
        self._max_delivered_seq = -1
        self.counters = {k: 0 for k in COUNTERS}

    # -- state -------------------------------------------------------------------------
    def backlog_bytes(self, now_s: float) -> float:
        """Bytes queued in the transmitter and not yet on the air at ``now_s`` (0 when uncapped)."""
        if self._bps is None or self._tx_free_at <= now_s:
            return 0.0
        return (self._tx_free_at - now_s) * self._bps

    def in_flight(self) -> int:
        """Datagrams pushed and not yet delivered (lost ones excluded)."""
        return len(self._heap)

    def next_due_s(self) -> float | None:
        """Arrival time of the next datagram, s (None: nothing in flight)."""
        return self._heap[0][0] if self._heap else None

    # -- the queue ---------------------------------------------------------------------
    def _delay_s(self, u: float) -> float:
        s = self.spec
        return (s.latency_ms + s.jitter_ms * (2.0 * u - 1.0)) * 1e-3

    def push(self, data: bytes, now_s: float, meta: object = None) -> bool:
        """Offer one datagram at time ``now_s`` (s); ``meta`` travels with it (e.g. the address).

        Returns False if the transmit queue dropped it (the sender may count it), else True
        (it may still be lost on the way).
        """
        c = self.counters
        spec = self.spec
        n = len(data)
        c["offered"] += 1
        c["bytes_offered"] += n
        u_loss, u_reorder, u_delay, u_dup, u_dup_delay = self.rng.random(5).tolist()
        seq = self._seq
        self._seq += 1
        sent_at = now_s
        if self._bps is not None:
            if self.backlog_bytes(now_s) + n > spec.queue_bytes:
                c["dropped_queue"] += 1
                return False
            start = max(now_s, self._tx_free_at)
            sent_at = start + n / self._bps
            self._tx_free_at = sent_at
        if u_loss < spec.loss:
            c["dropped_loss"] += 1
            return True
        delay = 0.0 if u_reorder < spec.reorder else self._delay_s(u_delay)
        self._schedule(sent_at + delay, seq, data, now_s, meta)
        if u_dup < spec.dup:
            c["duplicated"] += 1
            self._schedule(sent_at + self._delay_s(u_dup_delay), seq, data, now_s, meta)
        return True

    def _schedule(self, due_s: float, seq: int, data: bytes, pushed_s: float, meta: object) -> None:
        heapq.heappush(self._heap, (due_s, self._order, seq, data, pushed_s, meta))
        self._order += 1

    def pop_due(self, now_s: float) -> list[bytes]:
        """The datagrams that have arrived by ``now_s``, in arrival order."""
        return [d for d, _ in self.pop_due_with_meta(now_s)]

    def pop_due_with_meta(self, now_s: float) -> list[tuple[bytes, object]]:
        """As :meth:`pop_due`, each with the ``meta`` it was pushed with."""
        out: list[tuple[bytes, object]] = []
        heap, c = self._heap, self.counters
        while heap and heap[0][0] <= now_s:
            due, _, seq, data, pushed, meta = heapq.heappop(heap)
            if seq < self._max_delivered_seq:
                c["reordered"] += 1
            self._max_delivered_seq = max(self._max_delivered_seq, seq)
            if due > pushed:
                c["delayed"] += 1
            c["delivered"] += 1
            c["bytes_delivered"] += len(data)
            out.append((data, meta))
        return out


__all__ = ["BITS_PER_BYTE", "COUNTERS", "ImpairmentSpec", "ImpairmentSpecError", "LinkImpairment",
           "LinkImpairmentConfig", "check_spec", "impairment_from_section", "parse_impairment_spec"]
