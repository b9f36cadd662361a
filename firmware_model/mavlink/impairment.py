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

import dataclasses
import heapq
import math
from dataclasses import dataclass, fields

import numpy as np

from foldquad_core.config import ConfigError, Section
from foldquad_core.tunables import config_keys, declaration, read_section, tunable, validate

#: Bits on the wire per byte of a serial radio link (start + 8 data + stop).
BITS_PER_BYTE = 10


class ImpairmentSpecError(ValueError):
    """A bad impairment spec; ``key`` names the offending key."""

    def __init__(self, where: str, key: str, value: object, reason: str) -> None:
        self.key = key
        super().__init__(f"{where}: {key}={value}: {reason}")


@dataclass(frozen=True)
class ImpairmentSpec:
    """Impairment of one link direction (all zero = a perfect link); each field a tunable.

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
        Data-rate cap, bit/s (0 = none, else >= 300), at 10 bits per byte.
    queue_bytes : int
        Transmit queue of the capped link, bytes (tail drop beyond).
    """

    loss: float = tunable(0.0, unit="", min=0.0, max=1.0, description="probability a datagram is lost")
    latency_ms: float = tunable(0.0, unit="ms", min=0.0, max=10_000.0, description="mean one-way delay")
    jitter_ms: float = tunable(0.0, unit="ms", min=0.0, max=10_000.0,
                               description="half-width of the uniform delay spread (<= latency_ms)")
    dup: float = tunable(0.0, unit="", min=0.0, max=1.0, description="probability a datagram arrives twice")
    reorder: float = tunable(0.0, unit="", min=0.0, max=1.0,
                             description="probability a datagram skips the latency (needs latency_ms > 0)")
    baud: float = tunable(0.0, unit="bit/s", min=0.0, max=1e9, description="data-rate cap, 10 bits per byte (0 = none)")
    queue_bytes: int = tunable(4096, unit="B", min=64, max=16 * 1024 * 1024,
                               description="transmit queue of a capped link (tail drop beyond)")

    def __post_init__(self) -> None:
        validate(self)
        why = cross_check(self)
        if why:
            key, reason = why
            raise ConfigError(f"<{type(self).__name__}>", key, getattr(self, key), reason)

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
        parts = [f"{f.name}={getattr(self, f.name):g}" for f in fields(self)
                 if getattr(self, f.name) != f.default]
        return ",".join(parts) if parts else "none"


def cross_check(spec: ImpairmentSpec) -> tuple[str, str] | None:
    """(key, reason) of the first rule between fields that ``spec`` breaks, else None."""
    if spec.jitter_ms > spec.latency_ms:
        return "jitter_ms", f"must be <= latency_ms ({spec.latency_ms:g}): delays are latency ± jitter"
    if spec.reorder > 0 and spec.latency_ms == 0:
        return "reorder", "needs latency_ms > 0 (a reordered datagram skips the latency)"
    if 0 < spec.baud < 300:
        return "baud", "must be 0 (no cap) or >= 300 bit/s"
    return None


_KEYS = config_keys(ImpairmentSpec)


def parse_impairment_spec(text: str, where: str = "--gcs-impairment") -> ImpairmentSpec:
    """``loss=0.1,latency_ms=50,...`` → :class:`ImpairmentSpec` (``none`` or ``""`` = perfect link).

    Every value is checked against the field's declaration (:func:`foldquad_core.config.check_number`,
    as the YAML keys are).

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
    raws: dict[str, str] = {}
    for part in text.split(","):
        part = part.strip()
        key, sep, raw = part.partition("=")
        key, raw = key.strip(), raw.strip()
        if not sep or not key:
            raise ImpairmentSpecError(where, key or part, raw, "expected key=value")
        if key not in _KEYS:
            raise ImpairmentSpecError(where, key, raw, f"unknown key (known: {', '.join(_KEYS)})")
        if key in values:
            raise ImpairmentSpecError(where, key, raw, "given twice")
        try:
            v: float | int = float(raw)
        except ValueError:
            raise ImpairmentSpecError(where, key, raw, "not a number") from None
        is_int = isinstance(ImpairmentSpec.__dataclass_fields__[key].default, int)
        why = declaration(ImpairmentSpec, key).reason(v, int if is_int else float)
        if why:
            raise ImpairmentSpecError(where, key, raw, why)
        values[key] = int(v) if is_int else v
        raws[key] = raw
    probe = dataclasses.replace(_UNCHECKED, **values)
    why2 = cross_check(probe)
    if why2:
        raise ImpairmentSpecError(where, why2[0], raws.get(why2[0], getattr(probe, why2[0])), why2[1])
    return ImpairmentSpec(**values)


def impairment_from_section(sec: Section) -> ImpairmentSpec:
    """Read a YAML mapping with the spec's keys (all optional); raises ConfigError naming the key."""
    values = read_section(ImpairmentSpec, sec)
    why = cross_check(dataclasses.replace(_UNCHECKED, **values))
    if why:
        raise sec.error(why[0], values[why[0]], why[1])
    return ImpairmentSpec(**values)


class _Unchecked(ImpairmentSpec):
    """The fields without the checks (to test a combination before building the real spec)."""

    def __post_init__(self) -> None:
        pass


_UNCHECKED = _Unchecked()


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
           "LinkImpairmentConfig", "cross_check", "impairment_from_section", "parse_impairment_spec"]
