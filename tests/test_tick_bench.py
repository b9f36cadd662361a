"""`foldquad bench tick` (foldquad/bench/tick.py, tick_parts.py, tick_probe.py): the bench runs and
says what it measured. Timings are not asserted (a shared 2-core machine); the figures' shape is."""

from __future__ import annotations

import json
import math
import time

import pytest

from foldquad.bench.tick import JSON_KEYS, TickBenchError, TickConfig, flown_parts, part_costs_us
from foldquad.bench.tick_parts import FEATURES, PARTS, PROCESSES, ROUND_TRIP, TICK_MARKERS, TickPart, parts_of
from foldquad.bench.tick_probe import PartTimer, TargetNotFound, resolve
from foldquad.cli import main


def test_every_target_of_every_part_exists():
    # a renamed or moved method fails here, in a second, not after a flight
    for part in PARTS:
        for target in part.targets:
            resolve(target)
    for target in TICK_MARKERS.values():
        resolve(target)
    for process in PROCESSES:
        parts_of(process)   # no target timed twice in one process


def test_a_missing_target_is_named():
    with pytest.raises(TargetNotFound, match="FcProcess._no_such_method"):
        resolve("firmware_model.fc_process:FcProcess._no_such_method")
    with pytest.raises(ValueError, match="budget_us"):
        TickPart("fc.x", "fc", ("a:b",), budget_us=0.0)
    with pytest.raises(ValueError, match="process"):
        TickPart("fc.x", "gcs", ("a:b",), budget_us=1.0)


class _Nested:
    def outer(self) -> None:
        self.inner()

    def inner(self) -> None:
        time.sleep(0.02)


def test_the_probe_times_each_call_exclusive_of_the_wrapped_calls_it_makes():
    timer = PartTimer()
    for name in ("outer", "inner"):
        setattr(_Nested, name, timer.wrap(name, getattr(_Nested, name)))
    try:
        n = _Nested()
        for _ in range(3):
            n.outer()
    finally:
        for name in ("outer", "inner"):
            setattr(_Nested, name, getattr(_Nested, name).__wrapped__)
    s = timer.summary()
    assert s["outer"]["calls"] == s["inner"]["calls"] == 3
    # the 20 ms sleep is the inner call's; the outer call keeps only its own few µs
    # (5 ms: room for a descheduled moment on a loaded machine, still 4x below the sleep)
    assert s["inner"]["median_ns"] >= 20e6
    assert s["outer"]["median_ns"] < 5e6


def test_part_costs_are_median_call_times_calls_per_tick_and_an_uncalled_part_is_named():
    probes = {"sitl": {"ticks": 100, "targets": {}},
              "fc": {"ticks": 100, "targets": {"m:A.f": {"calls": 10, "median_ns": 200_000.0},
                                               "m:A.g": {"calls": 100, "median_ns": 3_000.0}}}}
    parts = (TickPart("fc.a", "fc", ("m:A.f", "m:A.g"), budget_us=1.0),)
    # f: 200 us x 10 calls / 100 ticks = 20 us; g: 3 us per tick
    assert part_costs_us(probes, parts) == {"fc.a": pytest.approx(23.0)}
    with pytest.raises(TickBenchError, match="fc.b"):
        part_costs_us(probes, (TickPart("fc.b", "fc", ("m:A.h",), budget_us=1.0),))


def test_the_default_configuration_is_the_fullest_and_every_part_is_flown():
    # --controller default --estimator ekf with a one-tick bus latency calls the EKF, both
    # observers, the delay predictor and the morphing preview: every part is measured (none left
    # out of the table)
    assert TickConfig().features() == frozenset(FEATURES)
    assert flown_parts(TickConfig().features()) == PARTS
    added = {"fc.estimator", "fc.disturbance_observers", "fc.delay_predictor", "fc.morph_preview", "fc.rate_filter"}
    assert added <= {p.name for p in PARTS}
    # the paper's setup (truth, no observers, no compensation, no preview, no rate filter) leaves
    # exactly those five out
    paper = flown_parts(TickConfig(controller="paper", estimator="truth").features())
    assert {p.name for p in PARTS} - {p.name for p in paper} == added
    # no bus latency: the delay compensation predicts over 0 ticks, i.e. is never called
    assert "delay_compensation" not in TickConfig(bus_latency_ms=0.0).features()
    assert TickConfig(controller="paper", estimator="ekf").features() == {"ekf"}


def test_a_required_feature_is_checked_and_a_flown_part_must_still_be_called():
    with pytest.raises(ValueError, match="requires"):
        TickPart("fc.x", "fc", ("a:b",), budget_us=1.0, requires=("gpu",))
    with pytest.raises(ValueError, match="--estimator"):
        TickConfig(estimator="ukf")
    ekf_part = TickPart("fc.e", "fc", ("m:E.step",), budget_us=1.0, requires=("ekf",))
    plain = TickPart("fc.a", "fc", ("m:A.f",), budget_us=1.0)
    assert flown_parts(frozenset(), (ekf_part, plain)) == (plain,)
    assert flown_parts(frozenset({"ekf"}), (ekf_part, plain)) == (ekf_part, plain)
    probes = {"sitl": {"ticks": 10, "targets": {}}, "fc": {"ticks": 10, "targets": {"m:A.f": {"calls": 10,
                                                                                           "median_ns": 1000.0}}}}
    # flown with the EKF but its target never called: the rule still stops the bench, naming the part
    with pytest.raises(TickBenchError, match="fc.e"):
        part_costs_us(probes, flown_parts(frozenset({"ekf"}), (ekf_part, plain)))
    assert part_costs_us(probes, flown_parts(frozenset(), (ekf_part, plain))) == {"fc.a": pytest.approx(1.0)}


@pytest.mark.mavlink
def test_the_short_bench_flies_and_prints_every_part_and_budget(capsys):
    rc = main(["bench", "tick", "--short", "--json"])
    out = capsys.readouterr().out
    # 0 within budgets, 1 over one: either is a bench that ran (timings are not judged here)
    assert rc in (0, 1)
    r = json.loads(out)
    assert tuple(r) == JSON_KEYS
    names = {p.name for p in PARTS} | {ROUND_TRIP}
    assert set(r["parts"]) == set(r["budget_us"]) == names
    assert all(math.isfinite(v) and v >= 0.0 for v in r["parts"].values())
    assert all(v > 0.0 for v in r["budget_us"].values())
    for key in ("compute_limit_rtf", "inprocess_rtf", "lockstep_rtf"):
        assert math.isfinite(r[key]) and r[key] > 0.0
    assert set(r["peak_rss_mb"]) == {"sitl", "fc"} and all(v > 0.0 for v in r["peak_rss_mb"].values())
    # the compute limit is the tick over the sum of the parts (2-decimal rounding)
    assert r["compute_limit_rtf"] == pytest.approx(10_000.0 / sum(r["parts"].values()), rel=1e-2)
