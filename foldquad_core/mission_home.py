"""The home position of ``configs/missions/settings.yaml``: the NED origin of missions, read by
the vehicle (with the rest of its mission settings, ``firmware_model.mission.settings``) and by
the ground station (to write and read mission files about the same home), which must not need
the firmware to do it."""

from __future__ import annotations

from pathlib import Path

from foldquad_core.config import Section, load_yaml, resolve_config
from foldquad_core.geo import HomePosition

#: Keys of the ``home:`` section.
HOME_KEYS = ("latitude_deg", "longitude_deg", "altitude_amsl_m")


def home_from_section(h: Section) -> HomePosition:
    """The validated home position of a ``home:`` section.

    Raises
    ------
    ConfigError
        Naming the file, key and bad value (unknown key, latitude outside ±85°, longitude
        outside ±180°, altitude outside −500 … 9000 m).
    """
    h.check_known(HOME_KEYS)
    return HomePosition(h.float("latitude_deg", min=-85.0, max=85.0),
                        h.float("longitude_deg", min=-180.0, max=180.0),
                        h.float("altitude_amsl_m", min=-500.0, max=9000.0))


def load_mission_home(name_or_path: str | Path = "settings") -> HomePosition:
    """The home position of a mission-settings file (default ``configs/missions/settings.yaml``).

    Raises
    ------
    ConfigError
        Naming the file, key and bad value.
    """
    return home_from_section(load_yaml(resolve_config(name_or_path, "missions")).section("home"))


__all__ = ["HOME_KEYS", "home_from_section", "load_mission_home"]
