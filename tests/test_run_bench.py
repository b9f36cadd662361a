"""`foldquad bench run` (foldquad/bench/run.py): lockstep / in-process pairs, the median pair reported.
Timings are not asserted (a shared 2-core machine): the figures' shape and the median's choice are."""

from __future__ import annotations

import math

import pytest

from foldquad.bench.run import LOCKSTEP_RATIO_TARGET, RSS_TARGET_MB, bench_pairs
from foldquad.cli import main


@pytest.mark.mavlink
def test_two_pairs_report_the_lower_middle_pair_with_every_ratio():
    # GIVEN two pairs of a 3 s hover (lockstep, then in process)
    r = bench_pairs(2, duration_s=3.0)
    ratios = r["lockstep_over_in_process_pairs"]
    # THEN both ratios are listed, positive and finite, and the reported run is the lower middle
    # one: its own ratio and real-time factors (the pair's figures stay together)
    assert r["pairs"] == 2 and len(ratios) == 2 and all(math.isfinite(x) and x > 0 for x in ratios)
    assert r["lockstep_over_in_process"] == min(ratios)
    assert r["lockstep_over_in_process"] == round(r["real_time_factor"] / r["in_process_real_time_factor"], 3)
    assert r["duration_s"] == 3.0 and r["real_time_factor_aim"] == 50.0 and r["peak_rss_target_mb"] == RSS_TARGET_MB
    assert LOCKSTEP_RATIO_TARGET == 0.7
    # AND the breakdown keeps the controller's EKF and its work after the reply out of its MAVLink
    # figure (until 2026-12-25 both were in it: 1.25 of a 4.6 s flight looked like decoding): each is
    # its own row, every row a non-negative time within the flight's wall time
    b = r["breakdown_s"]
    assert b["estimator_s"] > 0.0 and b["fc_after_reply_s"] > 0.0 and b["mavlink_fc_decode_encode_send_s"] > 0.0
    assert all(0.0 <= v <= r["total_wall_time_s"] for v in b.values()), b


@pytest.mark.parametrize("pairs", [0, 21])
def test_a_pair_count_out_of_range_is_refused_naming_it(pairs, capsys):
    with pytest.raises(ValueError, match=f"pairs must be in \\[1, 20\\], got {pairs}"):
        bench_pairs(pairs)
    assert main(["bench", "run", "--pairs", str(pairs)]) == 2
    assert f"--pairs must be in [1, 20], got {pairs}" in capsys.readouterr().err
