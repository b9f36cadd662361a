"""The emulated radio wired into GcsLink: missions through a lossy, slow, capped link; counters; determinism.

The vehicle runs in this process (Simulator + FlightController + Commander, the link polled
after every 10 ms tick, paced to the wall clock) and the ground station is the project's
pymavlink client (foldquad.gcs.VehicleLink) in a thread, on the GCS link's default remote.
The radios count wall time here (as foldquad-fc --realtime does), so 50 ms of latency is
50 ms for the client's timeouts too.
"""

from __future__ import annotations

import math

import pytest

from foldquad.bench.gcs_link import Vehicle, same_items, transfer, twenty_items
from foldquad.gcs import EXIT_NO_ANSWER
from firmware_model.mavlink.impaired_link import TelemetryBudget


@pytest.mark.mavlink
def test_twenty_item_mission_uploads_and_downloads_intact_through_a_lossy_capped_link():
    # GIVEN the GCS link as a 57 600-baud radio losing 10 % each way with 50 ms latency
    v = Vehicle("baud=57600,loss=0.1,latency_ms=50", seed=1)
    items = twenty_items()
    try:
        res = transfer(v, items)
        summary = v.link.impairment_summary()
    finally:
        v.close()
    assert "error" not in res, res.get("error")
    # THEN the vehicle accepted it and gives back the same 20 items
    assert res["upload_result"] == 0
    assert same_items(res["downloaded"], items)
    assert v.com.executor.mission is not None and v.com.executor.mission.count == 20
    s = summary["gcs"]
    # the radio really lost and delayed: 10 % of some hundreds of datagrams each way
    for d in ("to_gcs", "from_gcs"):
        c = s[d]
        assert c["offered"] > 40 and c["dropped_loss"] > 0 and c["delayed"] == c["delivered"]
        assert abs(c["dropped_loss"] / c["offered"] - 0.1) < 4 * math.sqrt(0.09 / c["offered"])
    assert "api" not in summary   # the API link stays perfect


@pytest.mark.mavlink
def test_capped_link_scales_telemetry_and_replies_go_first():
    # GIVEN a 9600-baud radio: 960 B/s, of which telemetry may use half (480 B/s) while the
    # configured streams need ~3 kB/s WHEN a 20-item mission is uploaded and downloaded
    v = Vehicle("baud=9600", seed=2)
    items = twenty_items()
    try:
        res = transfer(v, items)
        tel = v.link.impairment_summary()["gcs"]["telemetry"]
        out = v.link.impairment_summary()["gcs"]["to_gcs"]
    finally:
        v.close()
    assert "error" not in res, res.get("error")
    assert res["upload_result"] == 0 and same_items(res["downloaded"], items)
    # THEN the streams were scaled (PX4's multiplier) instead of flooding the radio: the default
    # streams are ~1.3 kB/s (ATTITUDE 20 Hz, ACTUATOR_OUTPUT_STATUS 5 Hz, ...), so (480 - heartbeat)
    # / 1300 ~ 0.35; bounds 0.1 .. 0.6 leave room for the message sizes MAVLink 2 trims ...
    assert 0.1 < tel["rate_mult"] < 0.6 and tel["telemetry_scaled_out"] > 0
    assert tel["replies_queue_dropped"] == 0 and out["dropped_queue"] == 0
    # ... and the mission went first: 40 round trips of ~40 + ~50 B (94 ms of air time) plus at most
    # 50 ms of telemetry queued ahead each, i.e. <= ~0.15 s per round trip; 2x margin for a loaded machine
    assert res["upload_s"] < 20 * 0.3 and res["download_s"] < 20 * 0.3


@pytest.mark.mavlink
def test_without_replies_first_the_same_cap_slows_the_mission():
    # the comparison that shows why: telemetry allowed to fill the radio's 4 kB queue (4.3 s at 9600 baud)
    # and every stream at its full rate -> each reply waits behind seconds of telemetry
    greedy = TelemetryBudget(telemetry_share=1.0, telemetry_backlog_ms=10_000.0, min_rate_mult=1.0)
    v = Vehicle("baud=9600", budget=greedy, seed=2)
    items = twenty_items()[:3]
    try:
        res = transfer(v, items, timeout_s=60.0)
    finally:
        v.close()
    # it either fails for want of answers (the vehicle's replies wait behind seconds of telemetry,
    # so the client's retries run out: EXIT_NO_ANSWER — not any exception, which would hide a bug)
    # or the 8 round trips (count + 3 items each way, list + ack) take far longer than the
    # ~1.2 s they need with replies first (~0.15 s each, the test above): > 3 s
    if "error" in res:
        assert res["exit_code"] == EXIT_NO_ANSWER, res["error"]
    else:
        assert res["upload_result"] == 0 and same_items(res["downloaded"], items)
        assert res["upload_s"] + res["download_s"] > 3.0, res


def test_lockstep_counters_repeat_exactly_for_a_seed():
    # GIVEN both clocks driven by simulation time (nothing read from the wall) WHEN the same 5 s
    # of telemetry pass twice THEN the radios' counters are identical; another seed differs
    def run(seed: int) -> dict:
        t = {"s": 0.0}
        v = Vehicle("loss=0.2,latency_ms=30,jitter_ms=20,dup=0.05,baud=57600", seed=seed,
                    clock=lambda: t["s"], impairment_clock=lambda: t["s"])
        try:
            for _ in range(500):
                v.tick()
                t["s"] += 0.01
            return v.link.impairment_summary()
        finally:
            v.close()

    a, b, c = run(5), run(5), run(6)
    assert a == b
    assert a["gcs"]["to_gcs"]["offered"] > 100 and a["gcs"]["to_gcs"]["dropped_loss"] > 0
    assert a["gcs"]["to_gcs"]["duplicated"] > 0
    assert a != c


def test_perfect_links_take_the_old_path():
    v = Vehicle("none")
    try:
        assert all(ep.impaired is None for ep in v.link.endpoints)
        assert v.link.impairment_summary() is None
    finally:
        v.close()


def _cli(*argv: str):
    import subprocess
    import sys
    from pathlib import Path
    return subprocess.run([sys.executable, *argv], capture_output=True, text=True, timeout=120,
                          cwd=Path(__file__).resolve().parent.parent)


@pytest.mark.parametrize("argv, word", [
    (("-m", "firmware_model.fc_process", "--gcs-impairment", "loss=2"), "loss=2"),
    (("-m", "firmware_model.fc_process", "--gcs-impairment", "latency_ms=5,jitter_ms=9"), "jitter_ms=9"),
    (("-m", "firmware_model.fc_process", "--gcs-impairment", "lag=5"), "lag=5"),
    (("-m", "firmware_model.fc_process", "--scenario", "hover", "--gcs-impairment", "loss=0.1"), "--scenario"),
    (("-m", "foldquad.cli", "run", "--gcs-impairment", "baud=100"), "baud=100"),
    (("-m", "foldquad.cli", "run", "--scenario", "hover", "--gcs-impairment", "loss=0.1"), "no mission"),
])
def test_bad_gcs_impairment_is_one_line_exit_2(argv, word):
    r = _cli(*argv)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and word in lines[0]


@pytest.mark.slow
@pytest.mark.mavlink
def test_foldquad_run_flies_a_mission_through_the_radio_and_reports_its_counters(tmp_path):
    # GIVEN the radio on every ground-station link WHEN the hover mission is flown through it
    from test_hil_latency import run_retrying

    # the scenario's 150 s is a cap: at --speed max the vehicle flies on while the upload crawls through
    # the radio (4.6 s of wall time = 90 s of simulation seen), so give the mission room; the run ends
    # at the disarm anyway
    res = run_retrying("hover_mission", tmp_path / "r", seed=4, duration_s=600.0,
                       gcs_impairment="loss=0.1,latency_ms=50,baud=57600")
    assert res.ok, res.message + res.details
    g = res.summary["gcs_impairment"]
    # THEN it was flown and landed, and summary.json says what the radios did on the API link
    # (the one foldquad run flies through): ~10 % of about a thousand datagrams lost (the run ends at
    # the disarm, ~990 seen), within 4 sigma of the binomial; none dropped by the queue
    assert res.summary["ground_station"]["landed"]
    c = g["api"]["to_gcs"]
    assert c["offered"] > 500 and abs(c["dropped_loss"] / c["offered"] - 0.1) < 4 * math.sqrt(0.09 / c["offered"])
    assert c["delayed"] == c["delivered"] and c["dropped_queue"] == 0
    assert g["api"]["from_gcs"]["offered"] > 10 and g["api"]["telemetry"]["replies_queue_dropped"] == 0
