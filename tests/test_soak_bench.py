"""The soak benchmark's pure parts (foldquad/bench/soak.py): pack sizing, RSS figures, verdict."""

from __future__ import annotations

import pytest
import yaml

from foldquad.bench.soak import REPO, SHIPPED_PACK_ENDURANCE_S, rss_figures, soak_sitl_config, soak_verdict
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
