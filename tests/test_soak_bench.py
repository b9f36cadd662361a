"""The soak benchmark's pure parts (foldquad/bench/soak.py): pack sizing, RSS figures, verdict."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from foldquad.bench.soak import (REPO, SHIPPED_PACK_ENDURANCE_S, machine_stalls_at_misses, rss_figures,
                                 soak_sitl_config, soak_verdict)
from foldquad_sitl.battery import BatteryConfig


def test_the_soak_flies_a_pack_of_at_least_twice_its_flight():
    # 10 min of flood + 1 min baseline + take-off: ~12 min; the shipped pack hovers ~8 min
    # (the first 10-minute soak on a battery ended in RTL then land at t = 477 / 487 s)
    shipped = yaml.safe_load((REPO / "configs" / "sitl.yaml").read_text())["sitl"]["battery"]["capacity_mah"]
    cfg = soak_sitl_config(710.0)
    cap = cfg["sitl"]["battery"]["capacity_mah"]
    assert cap == pytest.approx(2200.0 * 4)          # ceil(2 x 710 / 468) = 4 packs
    assert cap / 2200.0 * SHIPPED_PACK_ENDURANCE_S >= 2.0 * 710.0
    assert soak_sitl_config(60.0)["sitl"]["battery"]["capacity_mah"] == pytest.approx(2200.0)
    assert shipped == pytest.approx(2200.0)
    # the rest of the config is the shipped one, and still a valid battery
    assert cfg["sitl"]["battery"]["cells"] == 3
    BatteryConfig(**{k: v for k, v in cfg["sitl"]["battery"].items()})


def test_rss_figures_tell_a_warm_up_from_a_leak():
    warm = rss_figures([(0.0, 100.0), (5.0, 103.0), (300.0, 103.1), (600.0, 103.2)])
    assert warm["growth"] == pytest.approx(3.2) and warm["second_half_growth"] == pytest.approx(0.1)
    leak = rss_figures([(0.0, 100.0), (300.0, 110.0), (600.0, 120.0)])
    assert leak["second_half_growth"] == pytest.approx(10.0)
    gone = rss_figures([(0.0, 100.0), (5.0, None)])
    assert gone["growth"] is None and gone["flood_end"] is None


def test_verdict_names_each_target():
    ok = {"during_flood": {"deadline_misses": 0, "inside_hover_bounds": True},
          "after_flood": {"armed": True, "mission_intact": True},
          "fc_rss_mb": {"growth": 3.0}, "heartbeat_gap_max_s": {"flood": 1.2}}
    assert all(soak_verdict(ok).values())
    bad = {**ok, "during_flood": {"deadline_misses": 1, "inside_hover_bounds": True}}
    v = soak_verdict(bad)
    assert v["zero_deadline_misses"] is False and sum(not x for x in v.values()) == 1
    assert soak_verdict({})["rss_growth_le_20mb"] is False   # nothing measured is not a pass


def test_a_miss_is_a_machine_stall_only_when_the_sitl_was_held_off_near_it():
    # the SITL's ticks at 10 ms on the wall clock, on time to 0.1 ms, except that the tick of
    # t = 2.00 s started 30 ms late (its loop held off: the whole machine stalled)
    t = np.arange(0.0, 5.0, 0.01)
    wall = t + 0.0001 * np.sin(t * 7.0)
    wall[t >= 1.995] += 0.030
    fc_t = np.array([1.0, 2.0, 2.05, 3.0])
    compute = np.array([200.0, 31_000.0, 12_000.0, 15_000.0])   # us: the last three are late
    # 2.00 s (at the stall) and 2.05 s (50 ms after it, within the 0.1 s window) are the stall;
    # 3.00 s is a miss of the controller's own; 1.00 s is on time and not listed
    assert machine_stalls_at_misses(fc_t, compute, t, wall) == [True, True, False]
    # no stall anywhere: no miss is one
    assert machine_stalls_at_misses(fc_t, compute, t, t.copy()) == [False, False, False]
    # a SITL held off by 4 ms (under SITL_STALL_S = 5 ms) is jitter, not a stall
    wall4 = t.copy()
    wall4[t >= 1.995] += 0.004
    assert machine_stalls_at_misses(fc_t, compute, t, wall4) == [False, False, False]
