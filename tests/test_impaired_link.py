"""Telemetry that fits a capped link, replies first (firmware_model/mavlink/impaired_link.py), with a fake clock."""

from __future__ import annotations

import numpy as np
import pytest

from foldquad_core.config import ConfigError, Section
from firmware_model.mavlink.impaired_link import (ClockRatio, ImpairedEndpoint, TelemetryBudget,
                                                  impairment_config_from_root, telemetry_rate_mult, with_cli_spec)
from firmware_model.mavlink.impairment import LinkImpairmentConfig, parse_impairment_spec

HB, ATT, POS = 0, 30, 32   # message ids: HEARTBEAT exempt, two scalable streams


def _endpoint(spec: str, budget: TelemetryBudget = TelemetryBudget()) -> ImpairedEndpoint:
    s = parse_impairment_spec(spec)
    return ImpairedEndpoint(LinkImpairmentConfig(s, s), budget, np.random.default_rng(1), np.random.default_rng(2),
                            exempt_ids=frozenset({HB}))


def test_rate_mult_is_pxs_bandwidth_formula():
    # budget 1000 B/s, heartbeat 100 B/s constant, 1800 B/s of streams -> (1000 - 100) / 1800 = 0.5
    assert telemetry_rate_mult(1000.0, 100.0, 1800.0, 0.02) == pytest.approx(0.5)
    assert telemetry_rate_mult(1e6, 100.0, 1800.0, 0.02) == 1.0
    assert telemetry_rate_mult(50.0, 100.0, 1800.0, 0.02) == 0.02   # never stops a stream
    assert telemetry_rate_mult(10.0, 0.0, 0.0, 0.02) == 1.0


def test_streams_are_thinned_to_the_multiplier_and_fit_the_link():
    # GIVEN a 9600-baud link (960 B/s; telemetry share 0.5 -> 480 B/s) and 40-B messages at
    # 20 Hz (ATT) and 10 Hz (POS) = 1200 B/s plus a 1 Hz heartbeat WHEN 60 s of streams are offered
    ep = _endpoint("baud=9600")
    rates = {HB: 1.0, ATT: 20.0, POS: 10.0}
    for mid in rates:
        ep.send(bytes(40), None, -10.0, msg_id=mid, telemetry=True)   # sizes known, on the air long before t = 0
    m = ep.update_rate_mult(rates, imp_per_wall_s=1.0)
    assert m == pytest.approx((480.0 - 40.0) / 1200.0)
    sent = {HB: 0, ATT: 0, POS: 0}
    t = 0.0
    for k in range(6000):               # 100 Hz scheduler ticks
        t = k * 0.01
        while (d := ep.next_deferred(t)) is not None:
            ep.send(bytes(40), None, t, msg_id=d[0], telemetry=True)
            sent[d[0]] += 1
        for mid, hz in rates.items():
            if k % int(100 / hz) == 0 and ep.admit_telemetry(mid, mid, t):
                ep.send(bytes(40), None, t, msg_id=mid, telemetry=True)
                sent[mid] += 1
        ep.due_out(t)
    # THEN the heartbeat keeps its rate, the others run at m x their rate (credit counter: +-1
    # message, +1 for one still deferred at the end); messages that met a busy radio waited, none was lost
    assert abs(sent[HB] - 60) <= 1
    assert abs(sent[ATT] - 1200 * m) <= 2 and abs(sent[POS] - 600 * m) <= 2
    assert ep.out.counters["dropped_queue"] == 0 and ep.counters["telemetry_superseded"] == 0
    # and the radio carried it: under the cap, nothing queued for long
    assert ep.out.backlog_bytes(t) < 100


def test_replies_go_first_behind_at_most_the_backlog_limit():
    # GIVEN a saturated 57600-baud radio (5760 B/s; 50 ms of backlog = 288 B) and far too much telemetry
    ep = _endpoint("baud=57600")
    t = 0.0
    waits = []
    for k in range(2000):
        t = k * 0.001
        while (d := ep.next_deferred(t)) is not None:
            ep.send(bytes(40), "gcs", t, msg_id=d[0], telemetry=True)
        for _ in range(5):             # 200 B per ms offered: 35 x the link
            if ep.admit_telemetry(ATT, None, t):
                ep.send(bytes(40), "gcs", t, msg_id=ATT, telemetry=True)
        if k % 100 == 50:
            # a mission reply: it enters at once; its air time starts after at most the backlog limit
            backlog = ep.out.backlog_bytes(t)
            ep.send(bytes(37), "gcs", t, msg_id=47, telemetry=False)
            waits.append(backlog / 5760.0)
        ep.due_out(t)
    assert ep.counters["replies_sent"] == 20 and ep.counters["replies_queue_dropped"] == 0
    # 288 B of telemetry backlog + one 40-B message admitted just under it: <= 57 ms of wait
    assert max(waits) <= (288 + 40) / 5760.0 + 1e-9
    assert ep.counters["telemetry_deferred"] > 0 and ep.counters["telemetry_superseded"] > 0
    # the radio ran at its cap: 2 s x 5760 B/s within 5 %
    assert abs(ep.out.counters["bytes_delivered"] - 2 * 5760) / (2 * 5760) < 0.05


def test_uncapped_link_admits_everything_and_delays():
    ep = _endpoint("latency_ms=50")
    assert not ep.capped and ep.update_rate_mult({ATT: 50.0}, 1.0) == 1.0
    assert ep.admit_telemetry(ATT, None, 0.0)
    ep.send(b"x" * 10, ("127.0.0.1", 1), 0.0, msg_id=ATT, telemetry=True)
    assert ep.due_out(0.049) == [] and ep.due_out(0.05) == [(b"x" * 10, ("127.0.0.1", 1))]
    ep.receive(b"y", ("127.0.0.1", 2), 1.0)
    assert ep.due_in(1.0499) == [] and ep.due_in(1.05) == [(b"y", ("127.0.0.1", 2))]
    s = ep.summary()
    assert s["to_gcs"]["delivered"] == 1 and s["from_gcs"]["delivered"] == 1 and s["to_gcs"]["spec"] == "latency_ms=50"


def test_lockstep_budget_follows_the_clock_ratio():
    # at x25 simulation speed one wall second carries 25 simulated seconds of radio time
    ep = _endpoint("baud=9600")
    rates = {HB: 1.0, ATT: 20.0, POS: 10.0}
    assert ep.update_rate_mult(rates, 25.0) == 1.0
    r = ClockRatio(window_s=2.0)
    for i in range(100):
        r.update(i * 0.05, i * 0.05 * 25.0)
    assert r.ratio == pytest.approx(25.0)


def test_yaml_section_per_link_and_cli_override():
    root = Section({"impairment": {"telemetry_share": 0.4,
                                   "gcs": {"to_gcs": {"baud": 57600}, "from_gcs": {"loss": 0.1}},
                                   "api": {"latency_ms": 20}}}, "gcs.yaml")
    cfg = impairment_config_from_root(root, ("gcs", "api"))
    assert cfg.budget.telemetry_share == 0.4
    assert cfg.links["gcs"].to_gcs.baud == 57600 and cfg.links["gcs"].from_gcs.loss == 0.1
    assert cfg.links["gcs"].to_gcs.loss == 0.0
    assert cfg.links["api"].to_gcs == cfg.links["api"].from_gcs and cfg.links["api"].to_gcs.latency_ms == 20
    over = with_cli_spec(cfg, parse_impairment_spec("loss=0.2"))
    assert all(c.to_gcs.loss == c.from_gcs.loss == 0.2 for c in over.links.values())
    assert not impairment_config_from_root(Section({}, "gcs.yaml"), ("gcs", "api")).active


@pytest.mark.parametrize("body, key", [
    ({"impairment": {"radio": {}}}, "impairment.radio"),
    ({"impairment": {"telemetry_share": 0}}, "impairment.telemetry_share"),
    ({"impairment": {"gcs": {"to_gcs": {"loss": 2}}}}, "impairment.gcs.to_gcs.loss"),
    ({"impairment": {"gcs": {"to_gcs": {}, "both": {}}}}, "impairment.gcs.both"),
    ({"impairment": {"api": {"jitter_ms": 5}}}, "impairment.api.jitter_ms"),
])
def test_bad_yaml_names_the_key(body, key):
    with pytest.raises(ConfigError) as ei:
        impairment_config_from_root(Section(body, "gcs.yaml"), ("gcs", "api"))
    assert ei.value.key == key
