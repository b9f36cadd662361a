"""Vehicle-side mission settings (``configs/missions/settings.yaml``): home, upload limits, protocol timing."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from foldquad_core.config import load_yaml, resolve_config
from foldquad_core.geo import HomePosition
from foldquad_core.mission_home import home_from_section
from firmware_model.mavlink.mission_protocol import MissionProtocolConfig
from firmware_model.mission.items import MissionLimits


@dataclass(frozen=True)
class MissionSettings:
    """Vehicle-side mission configuration.

    Attributes
    ----------
    home : HomePosition
        Home position (NED origin) used when no GPS home is known, e.g. in SITL.
    limits : MissionLimits
        Limits checked on upload.
    protocol : MissionProtocolConfig
        Mission-protocol timing.
    """

    home: HomePosition
    limits: MissionLimits
    protocol: MissionProtocolConfig


def load_mission_settings(name_or_path: str | Path = "settings") -> MissionSettings:
    """Read mission settings (default ``configs/missions/settings.yaml``).

    Raises
    ------
    ConfigError
        Naming the file, key and bad value.
    """
    root = load_yaml(resolve_config(name_or_path, "missions"))
    root.check_known(["home", "limits", "protocol"])
    home = home_from_section(root.section("home"))
    lim = root.section("limits")
    lim.check_known(["max_items", "max_altitude_m", "min_altitude_m", "max_distance_from_home_m",
                     "max_speed_m_s"])
    max_alt = lim.float("max_altitude_m", min=0.0, min_exclusive=True)
    min_alt = lim.float("min_altitude_m", 0.0)
    if min_alt >= max_alt:
        raise lim.error("min_altitude_m", min_alt, f"must be below max_altitude_m ({max_alt})")
    limits = MissionLimits(
        max_items=lim.int("max_items", min=1, max=65534),
        max_altitude_m=max_alt, min_altitude_m=min_alt,
        max_distance_from_home_m=lim.float("max_distance_from_home_m", min=0.0, min_exclusive=True),
        max_speed_m_s=lim.float("max_speed_m_s", min=0.0, min_exclusive=True))
    p = root.section("protocol", {})
    p.check_known(["item_timeout_s", "max_retries", "download_timeout_s", "ack_repeat_window_s"])
    defaults = MissionProtocolConfig()
    protocol = MissionProtocolConfig(
        item_timeout_s=p.float("item_timeout_s", defaults.item_timeout_s, min=0.0, min_exclusive=True),
        max_retries=p.int("max_retries", defaults.max_retries, min=0, max=100),
        download_timeout_s=p.float("download_timeout_s", defaults.download_timeout_s, min=0.0,
                                   min_exclusive=True),
        ack_repeat_window_s=p.float("ack_repeat_window_s", defaults.ack_repeat_window_s, min=0.0,
                                    min_exclusive=True))
    return MissionSettings(home=home, limits=limits, protocol=protocol)
