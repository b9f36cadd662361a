"""One impaired ground-station endpoint: the emulated radio around a socket, and telemetry that fits it.

:class:`ImpairedEndpoint` wraps both directions of one UDP link of
:class:`~firmware_model.mavlink.gcs_link.GcsLink` in a
:class:`~firmware_model.mavlink.impairment.LinkImpairment`: what the vehicle sends is
pushed into the outgoing one and written to the socket when it is due; what the socket
receives is pushed into the incoming one and handled when it is due. The link keeps no
socket itself (pure, testable with a fake clock).

When the outgoing direction has a data-rate cap the vehicle does what PX4 does per MAVLink
instance (``Mavlink::update_rate_mult``):

* **Streams scaled to fit.** The rate multiplier is ``(budget − constant) / scalable``
  clipped to [``min_rate_mult``, 1]: ``budget`` = ``telemetry_share`` × the capped data rate
  (PX4's default ``MAV_x_RATE`` is half the serial rate), ``constant`` = the HEARTBEAT
  (never scaled: clients declare a link lost without it), ``scalable`` = Σ rate × size of
  the other streams (sizes measured from the messages sent). Each stream then goes out on
  that fraction of its ticks (a credit counter per stream, so the average rate is exact).
* **Replies first.** Mission, command, parameter replies and STATUSTEXT always enter the
  radio; telemetry enters only while less than ``telemetry_backlog_ms`` of air time is
  queued in it, so a reply never waits behind more than that much telemetry: a capped link
  slows telemetry, never a mission upload. A stream message that finds the radio busy waits
  in the vehicle (as PX4 checks the free transmit buffer before a stream sends) and goes at
  the next poll with room; a newer message of the same stream replaces it (counted).

The two clocks: stream rates are wall-time rates (configs/gcs.yaml) while the radio runs on
the impairment clock (simulation time in lockstep). The budget is converted with the
measured ratio of the two (:class:`ClockRatio`; 1 in real time, ≈ the real-time factor in
lockstep at ``--speed max``).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from foldquad_core.config import Section
from foldquad_core.tunables import read_section, tunable, validate
from firmware_model.mavlink.impairment import (ImpairmentSpec, LinkImpairment, LinkImpairmentConfig,
                                               impairment_from_section)


@dataclass(frozen=True)
class TelemetryBudget:
    """How the vehicle fits its telemetry into a capped link (``impairment`` section of configs/gcs.yaml).

    Attributes
    ----------
    telemetry_share : float
        Share of the capped data rate the streams may use, (0, 1].
    telemetry_backlog_ms : float
        Telemetry enters the radio only while less than this much air time is queued, ms.
    min_rate_mult : float
        Lowest stream-rate multiplier, (0, 1] (streams slow down, never stop).
    """

    telemetry_share: float = tunable(0.5, unit="", min=0.0, min_exclusive=True, max=1.0,
                                     description="share of a capped link's data rate the telemetry streams may use")
    telemetry_backlog_ms: float = tunable(50.0, unit="ms", min=0.0, min_exclusive=True, max=10_000.0,
                                          description="telemetry enters a capped radio only below this much queued "
                                                      "air time")
    min_rate_mult: float = tunable(0.02, unit="", min=0.0, min_exclusive=True, max=1.0,
                                   description="lowest stream-rate multiplier on a capped link")

    def __post_init__(self) -> None:
        validate(self)


def telemetry_rate_mult(budget_bytes_s: float, constant_bytes_s: float, scalable_bytes_s: float,
                        min_mult: float) -> float:
    """PX4's bandwidth multiplier: the fraction of the scalable streams' rate that fits the budget."""
    if scalable_bytes_s <= 0.0:
        return 1.0
    return float(min(1.0, max(min_mult, (budget_bytes_s - constant_bytes_s) / scalable_bytes_s)))


class ClockRatio:
    """Impairment-clock seconds per wall second, measured over a sliding window.

    Parameters
    ----------
    window_s : float
        Wall time the estimate spans, s.
    """

    def __init__(self, window_s: float = 2.0) -> None:
        self.window_s = window_s
        self._points: deque[tuple[float, float]] = deque()
        self.ratio = 1.0

    def update(self, wall_s: float, imp_s: float) -> float:
        p = self._points
        if not p or wall_s - p[-1][0] >= self.window_s / 8.0:
            p.append((wall_s, imp_s))
        while len(p) > 2 and wall_s - p[1][0] >= self.window_s:
            p.popleft()
        if len(p) >= 2 and p[-1][0] - p[0][0] > 0.0:
            self.ratio = max((p[-1][1] - p[0][1]) / (p[-1][0] - p[0][0]), 1e-3)
        return self.ratio


class ImpairedEndpoint:
    """Both directions of one link through emulated radios (see the module docstring).

    Parameters
    ----------
    config : LinkImpairmentConfig
    budget : TelemetryBudget
    rng_out, rng_in : numpy.random.Generator
        One stream per direction.
    exempt_ids : set of int
        Stream message ids never scaled (HEARTBEAT).
    """

    def __init__(self, config: LinkImpairmentConfig, budget: TelemetryBudget, rng_out: np.random.Generator,
                 rng_in: np.random.Generator, exempt_ids: frozenset[int] = frozenset()) -> None:
        self.config = config
        self.budget = budget
        self.out = LinkImpairment(config.to_gcs, rng_out)
        self.inc = LinkImpairment(config.from_gcs, rng_in)
        self.exempt_ids = exempt_ids
        self.rate_mult = 1.0
        self._credit: dict[int, float] = {}
        self._size: dict[int, int] = {}
        bps = config.to_gcs.bytes_per_s
        self._backlog_limit = None if bps is None else bps * budget.telemetry_backlog_ms * 1e-3
        self.counters = {"telemetry_scaled_out": 0, "telemetry_deferred": 0, "telemetry_superseded": 0,
                         "telemetry_sent": 0, "replies_sent": 0, "replies_queue_dropped": 0}
        self._deferred: dict[int, Any] = {}   # stream message id -> the newest message waiting for room
        self.rate_mult_min = 1.0

    @property
    def capped(self) -> bool:
        return self._backlog_limit is not None

    # -- telemetry fitting -------------------------------------------------------------
    def update_rate_mult(self, stream_rates_hz: dict[int, float], imp_per_wall_s: float) -> float:
        """Recompute the multiplier from the streams' wall-time rates (message id → Hz)."""
        if not self.capped:
            return 1.0
        budget = self.budget.telemetry_share * self.config.to_gcs.bytes_per_s * imp_per_wall_s
        const = scal = 0.0
        for mid, hz in stream_rates_hz.items():
            b = hz * self._size.get(mid, 40)   # 40 B until one was sent (a typical telemetry message)
            if mid in self.exempt_ids:
                const += b
            else:
                scal += b
        self.rate_mult = telemetry_rate_mult(budget, const, scal, self.budget.min_rate_mult)
        self.rate_mult_min = min(self.rate_mult_min, self.rate_mult)
        return self.rate_mult

    def admit_telemetry(self, msg_id: int, msg: Any, now_s: float) -> bool:
        """Should this stream message go out now (asked before packing, so no sequence number is spent)?

        False: scaled out (this tick of the stream is skipped), or deferred (kept until the
        radio has room, see :meth:`ready_deferred`).
        """
        if not self.capped:
            return True
        if msg_id not in self.exempt_ids and self.rate_mult < 1.0:
            credit = self._credit.get(msg_id, 0.0) + self.rate_mult
            if credit < 1.0:
                self._credit[msg_id] = credit
                self.counters["telemetry_scaled_out"] += 1
                return False
            self._credit[msg_id] = credit - 1.0
        if self._deferred or self.out.backlog_bytes(now_s) >= self._backlog_limit:
            if msg_id in self._deferred:
                self.counters["telemetry_superseded"] += 1
                del self._deferred[msg_id]   # re-inserted last: the newest waits its turn
            self._deferred[msg_id] = msg
            self.counters["telemetry_deferred"] += 1
            return False
        return True

    def next_deferred(self, now_s: float) -> tuple[int, Any] | None:
        """The oldest deferred stream message if the radio now has room (removed), else None.

        Call it until None, sending each (the backlog grows with every send).
        """
        if not self._deferred or self.out.backlog_bytes(now_s) >= self._backlog_limit:
            return None
        mid = next(iter(self._deferred))
        return mid, self._deferred.pop(mid)

    # -- the two directions ------------------------------------------------------------
    def send(self, data: bytes, dest: Any, now_s: float, *, msg_id: int, telemetry: bool) -> None:
        """Hand one packed datagram to the outgoing radio."""
        if telemetry:
            self._size[msg_id] = len(data)
            self.counters["telemetry_sent"] += 1
        else:
            self.counters["replies_sent"] += 1
        if not self.out.push(data, now_s, dest) and not telemetry:
            self.counters["replies_queue_dropped"] += 1

    def due_out(self, now_s: float) -> list[tuple[bytes, Any]]:
        """(datagram, destination) pairs to write to the socket now."""
        return self.out.pop_due_with_meta(now_s)

    def receive(self, data: bytes, addr: Any, now_s: float) -> None:
        """A datagram the socket received (from ``addr``)."""
        self.inc.push(data, now_s, addr)

    def due_in(self, now_s: float) -> list[tuple[bytes, Any]]:
        """(datagram, sender) pairs that have arrived at the vehicle by now."""
        return self.inc.pop_due_with_meta(now_s)

    def summary(self) -> dict:
        return {"to_gcs": {"spec": self.config.to_gcs.describe(), **self.out.counters},
                "from_gcs": {"spec": self.config.from_gcs.describe(), **self.inc.counters},
                "telemetry": dict(self.counters, rate_mult=round(self.rate_mult, 4),
                                  rate_mult_min=round(self.rate_mult_min, 4))}


# --------------------------------------------------------------------------------------
# configs/gcs.yaml `impairment` section
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class GcsImpairmentConfig:
    """The ``impairment`` section: per link (name → LinkImpairmentConfig) and the telemetry budget."""

    links: dict
    budget: TelemetryBudget = TelemetryBudget()

    @property
    def active(self) -> bool:
        return any(c.active for c in self.links.values())


def _link_impairment(sec: Section) -> LinkImpairmentConfig:
    """``{loss: ...}`` (both directions) or ``{to_gcs: {...}, from_gcs: {...}}``."""
    if any(k in sec.data for k in ("to_gcs", "from_gcs")):
        sec.check_known(("to_gcs", "from_gcs"))
        return LinkImpairmentConfig(impairment_from_section(sec.section("to_gcs", {})),
                                    impairment_from_section(sec.section("from_gcs", {})))
    spec = impairment_from_section(sec)
    return LinkImpairmentConfig(spec, spec)


def impairment_config_from_root(root: Section, link_names: tuple[str, ...]) -> GcsImpairmentConfig:
    """Read the optional ``impairment`` section of configs/gcs.yaml (ConfigError naming the key)."""
    sec = root.section("impairment", {})
    budget = TelemetryBudget(**read_section(TelemetryBudget, sec, extra_keys=link_names))
    links = {name: _link_impairment(sec.section(name, {})) for name in link_names}
    return GcsImpairmentConfig(links, budget)


def load_gcs_impairment(path, link_names: tuple[str, ...] = ("gcs", "api")) -> GcsImpairmentConfig:
    """The ``impairment`` section of a configs/gcs.yaml file (absent: every link perfect)."""
    from foldquad_core.config import load_yaml

    return impairment_config_from_root(load_yaml(path), link_names)


def with_cli_spec(cfg: GcsImpairmentConfig, spec: ImpairmentSpec | None) -> GcsImpairmentConfig:
    """``--gcs-impairment``: the same spec on both directions of every link (replaces the YAML's)."""
    if spec is None:
        return cfg
    return GcsImpairmentConfig({name: LinkImpairmentConfig(spec, spec) for name in cfg.links}, cfg.budget)


__all__ = ["ClockRatio", "GcsImpairmentConfig", "ImpairedEndpoint", "TelemetryBudget", "impairment_config_from_root", "load_gcs_impairment",
           "telemetry_rate_mult", "with_cli_spec"]
