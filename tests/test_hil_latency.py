"""HIL-link latency (foldquad_sitl/hil_latency.py), target profiles (foldquad_core/targets.py), their options.

Tolerances on means are 4 sigma of the sample mean of a uniform (width/sqrt(12)/sqrt(N)),
plus the stated quantisation where a delay is rounded to whole physics steps.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from foldquad_core.config import ConfigError
from foldquad_core.targets import (LatencySpec, check_loop_rate, load_targets, resolve_hil_timing,
                                   select_target)
from foldquad_sitl.hil_latency import ActuatorDelay, SensorDelayLine

ROOT = Path(__file__).resolve().parent.parent


def test_sensor_delay_line_ages_are_mean_plus_minus_jitter_at_step_resolution():
    # GIVEN samples every 1 ms (physics) and ticks every 10 ms WHEN the latency is 20 ± 5 ms
    line = SensorDelayLine(LatencySpec(20.0, 5.0), np.random.default_rng(1))
    t_rec = 0
    line.record(0, 0)
    ages, sent = [], []
    for k in range(1, 20_001):
        t_k = k * 10_000
        while t_rec < t_k:
            t_rec += 1000
            line.record(t_rec, t_rec)
        ts, sample = line.sample_at(t_k)
        assert sample == ts          # the sample of that time, not another
        ages.append(t_k - ts)
        sent.append(ts)
    a = np.array(ages[10:], dtype=float) / 1000.0   # after the first 100 ms (nothing older exists before)
    # THEN every age is in [15, 25] ms rounded up to the 1 ms step: the newest sample not newer than t - d
    assert a.min() >= 15.0 and a.max() <= 25.0
    # mean of ceil(U(15, 25)) = 20.5 ms; 4 sigma of the mean
    assert abs(a.mean() - 20.5) < 4.0 * (10.0 / math.sqrt(12.0)) / math.sqrt(a.size) + 1e-9
    assert all(x <= y for x, y in zip(sent, sent[1:]))   # never an older sample than the tick before
    # the history stays bounded: from the last sample sent (<= 25 ms old) to now, plus one tick of steps
    assert len(line._samples) <= 25 + 10 + 1


def test_sensor_delay_line_never_goes_back_with_large_jitter():
    line = SensorDelayLine(LatencySpec(30.0, 30.0), np.random.default_rng(2))
    for t in range(0, 2_000_001, 1000):
        line.record(t, None)
    sent = [line.sample_at(k * 10_000)[0] for k in range(200)]
    assert all(x <= y for x, y in zip(sent, sent[1:]))
    assert max(k * 10_000 - s for k, s in enumerate(sent)) <= 60_000


def test_actuator_delay_adds_scaled_compute_jitter_and_latency():
    fixed = ActuatorDelay(LatencySpec(5.0, 0.0), np.random.default_rng(3), compute_time_scale=3.0)
    assert fixed.delay_us(100.0) == (300.0 + 5000.0, 300.0)
    assert fixed.delay_us(None) == (5000.0, 0.0)   # no report: only the bus latency
    d = ActuatorDelay(LatencySpec(10.0, 4.0), np.random.default_rng(4), compute_time_scale=2.0, compute_jitter_ms=1.0)
    v = np.array([d.delay_us(500.0)[0] for _ in range(20_000)]) / 1000.0
    # 1 ms compute + U(0, 1) ms jitter + U(6, 14) ms bus: in [7, 16] ms, mean 11.5 ms
    assert v.min() >= 7.0 and v.max() <= 16.0
    sigma = math.sqrt(1.0 / 12.0 + 64.0 / 12.0)
    assert abs(v.mean() - 11.5) < 4.0 * sigma / math.sqrt(v.size)
    assert not ActuatorDelay(LatencySpec(), np.random.default_rng(0)).active


def test_latency_spec_validation():
    with pytest.raises(ValueError, match="jitter_ms"):
        LatencySpec(1.0, 2.0)
    with pytest.raises(ValueError, match="mean_ms"):
        LatencySpec(-1.0)
    assert LatencySpec(3.0, 1.0).max_us == 4000.0


def test_default_targets_load_and_select():
    targets = load_targets()
    assert {"ideal", "desktop", "companion", "slow_mcu", "laggy_bus"} <= set(targets)
    slow = select_target("slow_mcu")
    assert (slow.compute_time_scale, slow.loop_rate_hz, slow.sensor_latency, slow.actuator_latency) == (
        8.0, 50, LatencySpec(5.0, 2.0), LatencySpec(5.0, 2.0))
    assert check_loop_rate(slow, 100) == 2
    assert check_loop_rate(select_target("ideal"), 100) == 1


def test_unknown_target_lists_the_known_ones():
    with pytest.raises(ConfigError) as ei:
        select_target("nope")
    msg = str(ei.value)
    assert "unknown target" in msg and "ideal" in msg and "slow_mcu" in msg and "'nope'" in msg


@pytest.mark.parametrize("body, key", [
    ("targets:\n  a:\n    sensor_latency_ms: 1\n    sensor_jitter_ms: 2\n", "targets.a.sensor_jitter_ms"),
    ("targets:\n  a:\n    compute_jitter_ms: 1\n", "targets.a.compute_jitter_ms"),
    ("targets:\n  a:\n    loop_rate_hz: 0\n", "targets.a.loop_rate_hz"),
    ("targets:\n  a:\n    loop_rate: 50\n", "targets.a.loop_rate"),
    ("targets:\n  a:\n    actuator_latency_ms: -3\n", "targets.a.actuator_latency_ms"),
    ("targets:\n  a:\n    compute_time_scale: .inf\n", "targets.a.compute_time_scale"),
    ("targets: {}\n", "targets"),
    ("target:\n  a: {}\n", "target"),
])
def test_bad_targets_file_names_the_key(tmp_path, body, key):
    f = tmp_path / "t.yaml"
    f.write_text(body)
    with pytest.raises(ConfigError) as ei:
        load_targets(f)
    assert ei.value.key == key


def test_loop_rate_must_divide_the_hil_rate(tmp_path):
    f = tmp_path / "t.yaml"
    f.write_text("targets:\n  odd:\n    loop_rate_hz: 30\n")
    with pytest.raises(ConfigError, match="targets.odd.loop_rate_hz"):
        check_loop_rate(select_target("odd", f), 100, f)


def test_resolve_timing_options_override_the_target():
    t = resolve_hil_timing("laggy_bus", sensor_latency_ms=2.0, sensor_jitter_ms=1.0)
    assert t.sensor_latency == LatencySpec(2.0, 1.0) and t.actuator_latency == LatencySpec(20.0, 5.0)
    assert t.slowdown is None and t.target == "laggy_bus" and t.loop_rate_hz == 100
    assert not resolve_hil_timing().active
    assert resolve_hil_timing(slowdown=2.0, actuator_latency_ms=3.0).actuator_latency == LatencySpec(3.0, 0.0)
    with pytest.raises(ValueError, match="--sensor-jitter-ms"):
        resolve_hil_timing(sensor_jitter_ms=1.0)
    with pytest.raises(ValueError, match="--compute-jitter-ms"):
        resolve_hil_timing(compute_jitter_ms=1.0)


def run_retrying(*args, **kw):
    """run_mavlink, again (up to 3 times) when another user took the instance between the free-port
    check and the bind (other engineers fly vehicles on this machine): that says nothing about the run."""
    from foldquad.run.orchestrator import run_mavlink

    for _ in range(3):
        res = run_mavlink(*args, **kw)
        if res.ok or "Address already in use" not in (res.details + res.message):
            return res
    return res


def _cli(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *argv], capture_output=True, text=True, timeout=120, cwd=ROOT)


@pytest.mark.parametrize("argv", [
    ("-m", "foldquad_sitl.sitl_process", "--target", "nope"),
    ("-m", "firmware_model.fc_process", "--target", "nope"),
    ("-m", "foldquad.cli", "run", "--target", "nope"),
])
def test_unknown_target_on_every_command_is_one_line_exit_2(argv):
    r = _cli(*argv)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "unknown target" in lines[0] and "slow_mcu" in lines[0]


@pytest.mark.parametrize("opts, word", [
    (("--sensor-jitter-ms", "5"), "--sensor-jitter-ms"),
    (("--latency-ms", "-1"), "--latency-ms"),
    (("--latency-ms", "2", "--actuator-jitter-ms", "3"), "--actuator-jitter-ms"),
    (("--realtime", "--sensor-latency-ms", "5"), "lockstep only"),
])
def test_bad_timing_options_exit_2(opts, word):
    for argv in (("-m", "foldquad_sitl.sitl_process", *opts), ("-m", "foldquad.cli", "run", *opts)):
        r = _cli(*argv)
        assert r.returncode == 2, r.stderr
        assert word in r.stderr and len(r.stderr.strip().splitlines()) == 1


@pytest.mark.mavlink
def test_latency_runs_repeat_exactly_in_lockstep(tmp_path):
    # GIVEN seeded latencies (no compute-time scale) WHEN the same run is flown twice
    # THEN the flights and the delays that happened are identical
    timing = resolve_hil_timing(sensor_latency_ms=10.0, sensor_jitter_ms=5.0, actuator_latency_ms=8.0,
                                actuator_jitter_ms=4.0)
    out = []
    for i in range(2):
        res = run_retrying("hover", tmp_path / f"r{i}", seed=3, timing=timing, duration_s=4.0)
        assert res.ok, res.message
        out.append(res.summary)
    a, b = out
    for key in ("position_error_max_m", "position_error_rms_m", "torque_cmd_max_abs_nm"):
        assert a[key] == b[key]
    la, lb = a["timing"]["hil_latency"], b["timing"]["hil_latency"]
    assert la == lb
    # 400 ticks of ceil(U(5, 15)) ms (whole physics steps): mean 10.5 ms, sigma of the mean 0.15 ms;
    # tick 0 has only the t = 0 sample (age 0), which moves the mean by 0.03 ms
    assert la["sensor_age"]["max_ms"] <= 15.0 and abs(la["sensor_age"]["mean_ms"] - 10.5) < 0.6
    assert 4.0 <= la["actuator_delay"]["min_ms"] and la["actuator_delay"]["max_ms"] <= 12.0
    assert abs(la["actuator_delay"]["mean_ms"] - 8.0) < 0.5   # 400 draws of U(4, 12): sigma of mean 0.12 ms


@pytest.mark.mavlink
def test_slow_target_holds_every_other_tick(tmp_path):
    res = run_retrying("hover", tmp_path / "r", seed=3, timing=resolve_hil_timing("slow_mcu"), duration_s=3.0)
    assert res.ok, res.message
    fc = res.summary["link"]["fc_counters"]
    assert fc["held_ticks"] == fc["ticks"] // 2          # 50 Hz loop on the 100 Hz HIL tick
    hl = res.summary["timing"]["hil_latency"]
    assert hl["target"] == "slow_mcu" and hl["compute_time_scale"] == 8.0 and hl["sensor_latency_ms"] == 5.0
    # the compute-time delay is at least the bus latency's minimum (3 ms) plus some compute time
    assert hl["actuator_delay"]["min_ms"] > 3.0
    fc_summary = json.loads((tmp_path / "r" / "fc_summary.json").read_text())
    assert fc_summary["compute_p50_us"] is not None
