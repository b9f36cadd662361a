"""The pure ground-station link impairment (firmware_model/mavlink/impairment.py): statistics, determinism, specs.

Statistical tolerances are 4 standard deviations of the estimator (binomial for fractions,
σ/√N for means), so a correct implementation fails less than once in ~15 000 runs, and the
seeds are fixed, so the tests are deterministic anyway.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from foldquad_core.config import ConfigError, Section
from firmware_model.mavlink.impairment import (ImpairmentSpec, ImpairmentSpecError, LinkImpairment,
                                               impairment_from_section, parse_impairment_spec)

N = 20_000


def _binomial_tol(p: float, n: int) -> float:
    return 4.0 * math.sqrt(p * (1.0 - p) / n)


def _drain(imp: LinkImpairment) -> list[tuple[float, bytes]]:
    """Every datagram still in flight with its exact arrival time."""
    out = []
    while (t := imp.next_due_s()) is not None:
        out.extend((t, d) for d in imp.pop_due(t))
    return out


def _feed(imp: LinkImpairment, n: int, spacing_s: float, size: int = 20) -> dict[int, float]:
    """Push n numbered datagrams ``spacing_s`` apart; return push time by number."""
    pushed = {}
    for i in range(n):
        t = i * spacing_s
        imp.push(i.to_bytes(4, "big") + bytes(size - 4), t)
        pushed[i] = t
    return pushed


def test_loss_fraction_is_binomial():
    # GIVEN 10 % loss WHEN 20 000 datagrams pass THEN the lost fraction is 0.1 within 4 sigma
    imp = LinkImpairment(parse_impairment_spec("loss=0.1"), np.random.default_rng(1))
    _feed(imp, N, 0.001)
    got = _drain(imp)
    c = imp.counters
    assert c["offered"] == N and c["dropped_loss"] + c["delivered"] == N == c["dropped_loss"] + len(got)
    assert abs(c["dropped_loss"] / N - 0.1) < _binomial_tol(0.1, N)
    assert c["delayed"] == 0 and c["reordered"] == 0   # no latency: delivered at once, in order


def test_latency_is_uniform_mean_plus_minus_jitter():
    imp = LinkImpairment(parse_impairment_spec("latency_ms=50,jitter_ms=20"), np.random.default_rng(2))
    pushed = _feed(imp, N, 0.001)
    delays = np.array([t - pushed[int.from_bytes(d[:4], "big")] for t, d in _drain(imp)]) * 1e3
    assert delays.size == N
    assert delays.min() >= 30.0 - 1e-9 and delays.max() <= 70.0 + 1e-9
    # mean of U(30, 70): sigma = 40/sqrt(12) ms per sample
    assert abs(delays.mean() - 50.0) < 4.0 * (40.0 / math.sqrt(12.0)) / math.sqrt(N)
    # the shape: a KS test against U(30, 70) does not reject at the 0.1 % level
    assert stats.kstest(delays, stats.uniform(loc=30.0, scale=40.0).cdf).pvalue > 1e-3
    # 1 ms apart with a 40 ms spread, most datagrams are overtaken by a later one
    assert imp.counters["reordered"] > N // 2
    assert imp.counters["delayed"] == N


def test_fixed_latency_keeps_order_and_reorder_skips_it():
    fifo = LinkImpairment(parse_impairment_spec("latency_ms=50"), np.random.default_rng(3))
    _feed(fifo, 2000, 0.001)
    order = [int.from_bytes(d[:4], "big") for _, d in _drain(fifo)]
    assert order == sorted(order) and fifo.counters["reordered"] == 0
    # GIVEN reorder 0.2 THEN 20 % (4 sigma) arrive with no delay, overtaking those in flight
    imp = LinkImpairment(parse_impairment_spec("latency_ms=50,reorder=0.2"), np.random.default_rng(4))
    pushed = _feed(imp, N, 0.001)
    arrivals = _drain(imp)
    zero = sum(1 for t, d in arrivals if t == pushed[int.from_bytes(d[:4], "big")])
    assert abs(zero / N - 0.2) < _binomial_tol(0.2, N)
    assert imp.counters["delayed"] == N - zero
    assert imp.counters["reordered"] > 0


def test_duplication_count_is_binomial():
    imp = LinkImpairment(parse_impairment_spec("dup=0.05,latency_ms=10,jitter_ms=5"), np.random.default_rng(5))
    _feed(imp, N, 0.001)
    got = _drain(imp)
    c = imp.counters
    assert abs(c["duplicated"] / N - 0.05) < _binomial_tol(0.05, N)
    assert len(got) == c["delivered"] == N + c["duplicated"]
    numbers = [int.from_bytes(d[:4], "big") for _, d in got]
    assert len(set(numbers)) == N   # every datagram arrived, the duplicates are copies


@pytest.mark.parametrize("baud", [57_600, 9_600])
def test_baud_cap_throughput_within_5_percent(baud):
    # GIVEN twice the capacity offered for 10 s WHEN the radio serialises at baud/10 B/s
    # THEN 1 s .. 10 s carry baud/10 B/s within 5 %, and the overflow is tail-dropped
    size = 100
    cap = baud / 10.0
    spacing = size / (2.0 * cap)
    imp = LinkImpairment(parse_impairment_spec(f"baud={baud},queue_bytes=2048"), np.random.default_rng(6))
    arrived = []
    t, i = 0.0, 0
    while t < 10.0:
        imp.push(bytes(size), t)
        arrived.extend((t, len(d)) for d in imp.pop_due(t))
        i += 1
        t = i * spacing
    window = sum(n for ta, n in arrived if 1.0 <= ta < 10.0)
    assert abs(window / 9.0 - cap) / cap < 0.05
    assert imp.counters["dropped_queue"] > 0
    assert imp.backlog_bytes(t) <= 2048
    # what is queued never exceeds the queue: the last datagram waited at most 2048 B of air time
    assert imp.counters["delivered"] + imp.counters["dropped_queue"] + imp.in_flight() == imp.counters["offered"]


def test_under_the_cap_every_datagram_passes_after_its_air_time():
    imp = LinkImpairment(parse_impairment_spec("baud=57600"), np.random.default_rng(7))
    imp.push(bytes(576), 0.0)   # 576 B at 5760 B/s = 0.1 s of air time
    assert imp.pop_due(0.0999) == [] and len(imp.pop_due(0.1)) == 1
    assert imp.counters["dropped_queue"] == 0 and imp.counters["delayed"] == 1


def test_same_seed_same_counters_and_arrivals():
    spec = parse_impairment_spec("loss=0.1,latency_ms=50,jitter_ms=20,dup=0.01,reorder=0.05,baud=57600")

    def run(seed: int):
        imp = LinkImpairment(spec, np.random.default_rng(seed))
        _feed(imp, 3000, 0.002, size=40)
        return imp.counters.copy(), _drain(imp)

    a, b, c = run(11), run(11), run(12)
    assert a == b
    assert a[0] != c[0]


def test_one_probability_does_not_shift_the_others():
    # the five uniforms per datagram are drawn whatever happens: the same losses with or without dup
    lost = []
    for spec in ("loss=0.1", "loss=0.1,dup=0.5"):
        imp = LinkImpairment(parse_impairment_spec(spec), np.random.default_rng(9))
        _feed(imp, 1000, 0.001)
        lost.append({int.from_bytes(d[:4], "big") for _, d in _drain(imp)})
    assert lost[0] == lost[1]


def test_perfect_link_passes_everything_at_once():
    spec = parse_impairment_spec("none")
    assert not spec.active and spec == ImpairmentSpec() and spec.describe() == "none"
    imp = LinkImpairment(spec, np.random.default_rng(0))
    imp.push(b"abc", 1.5)
    assert imp.pop_due(1.5) == [b"abc"]


def test_spec_round_trip():
    s = parse_impairment_spec(" loss=0.1, latency_ms=50,jitter_ms=20,dup=0.01,baud=57600 ")
    assert (s.loss, s.latency_ms, s.jitter_ms, s.dup, s.baud) == (0.1, 50.0, 20.0, 0.01, 57600.0)
    assert s.bytes_per_s == 5760.0
    assert parse_impairment_spec(s.describe()) == s


@pytest.mark.parametrize("text, key", [
    ("los=0.1", "los"), ("loss", "loss"), ("loss=abc", "loss"), ("loss=1.5", "loss"), ("loss=-0.1", "loss"),
    ("loss=nan", "loss"), ("latency_ms=10,jitter_ms=20", "jitter_ms"), ("reorder=0.1", "reorder"),
    ("baud=100", "baud"), ("queue_bytes=10.5", "queue_bytes"), ("loss=0.1,loss=0.2", "loss"),
    ("dup=inf", "dup"), ("=3", "=3"),
])
def test_bad_spec_names_the_key(text, key):
    with pytest.raises(ImpairmentSpecError) as ei:
        parse_impairment_spec(text)
    assert ei.value.key == key
    assert str(ei.value).startswith(f"--gcs-impairment: {key}=")
    assert "\n" not in str(ei.value)


def test_yaml_section_errors_name_the_key():
    assert impairment_from_section(Section({"loss": 0.2, "baud": 19200}, "gcs.yaml", "x")).loss == 0.2
    with pytest.raises(ConfigError, match=r"gcs.yaml: x.jitter_ms: must be <= latency_ms"):
        impairment_from_section(Section({"latency_ms": 1, "jitter_ms": 2}, "gcs.yaml", "x"))
    with pytest.raises(ConfigError, match=r"x.lost: unknown key"):
        impairment_from_section(Section({"lost": 0.2}, "gcs.yaml", "x"))
    with pytest.raises(ConfigError, match=r"x.loss: must be <= 1 \(got 2\)"):
        impairment_from_section(Section({"loss": 2}, "gcs.yaml", "x"))
