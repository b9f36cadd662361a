"""The commander's settings: limits, flight tasks and failsafe parameters (``configs/gcs.yaml``).

Sections ``commander`` (the :class:`~firmware_model.mission.executor.FlightTaskConfig` fields
and the commander's limits) and ``failsafe`` (:class:`~firmware_model.mission.failsafe.FailsafeConfig`,
the offboard loss timeout; the data-link timeout is the link's, read by
``load_gcs_link_config``). Read by the commander (ground-station runs) and, for the failsafes
and flight tasks, by the scenario driver of ``foldquad-fc --scenario``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from foldquad_core.config import CONFIGS_DIR, ConfigError, load_yaml
from foldquad_core.tunables import config_keys, read_section, tunable, validate
from firmware_model.mission.executor import FlightTaskConfig
from firmware_model.mission.failsafe import FailsafeConfig

GCS_CONFIG_FILE = CONFIGS_DIR / "gcs.yaml"


@dataclass(frozen=True)
class CommanderConfig:
    """Commander settings (``configs/gcs.yaml``: sections ``commander`` and ``failsafe``).

    Attributes
    ----------
    tasks : FlightTaskConfig
        How take-off, landing, RTL and formation changes fly.
    takeoff_altitude_m : float
        Take-off altitude above home when the command gives none (NaN), m.
    max_altitude_m : float
        Highest altitude a command may ask for, m above home.
    max_speed_m_s : float
        Largest speed DO_CHANGE_SPEED / DO_REPOSITION may set, m/s.
    max_transition_time_s : float
        Largest formation-change time limit a command may ask for, s.
    offboard_loss_timeout_s : float
        OFFBOARD without a setpoint for this long (wall time) falls back to hold, s.
    failsafe : FailsafeConfig
        Data-link loss, geofence, battery, stale-sensor and auto-disarm parameters
        (:mod:`firmware_model.mission.failsafe`, docs/failsafes.md).
    """

    tasks: FlightTaskConfig = field(default_factory=FlightTaskConfig)
    takeoff_altitude_m: float = tunable(2.0, unit="m", min=0.2, max=50.0, param="MIS_TAKEOFF_ALT",
                                        description="take-off altitude when NAV_TAKEOFF gives none")
    max_altitude_m: float = tunable(50.0, unit="m", min=0.0, min_exclusive=True, max=10000.0,
                                    description="highest altitude above home a command may ask for")
    max_speed_m_s: float = tunable(5.0, unit="m/s", min=0.0, min_exclusive=True, max=50.0,
                                   description="DO_CHANGE_SPEED / DO_REPOSITION speed limit")
    max_transition_time_s: float = tunable(30.0, unit="s", min=0.0, min_exclusive=True, max=600.0,
                                           description="largest formation-change time limit (param2)")
    offboard_loss_timeout_s: float = tunable(1.0, unit="s", min=0.1, max=60.0, param="COM_OF_LOSS_T",
                                             description="OFFBOARD setpoint loss timeout (wall time), then hold")
    failsafe: FailsafeConfig = field(default_factory=FailsafeConfig)

    def __post_init__(self) -> None:
        validate(self)
        if self.takeoff_altitude_m > self.max_altitude_m:
            raise ConfigError("<CommanderConfig>", "takeoff_altitude_m", self.takeoff_altitude_m,
                              f"must not exceed max_altitude_m ({self.max_altitude_m})")
        if not isinstance(self.failsafe, FailsafeConfig):
            raise ConfigError("<CommanderConfig>", "failsafe", self.failsafe, "must be a FailsafeConfig")


def load_commander_config(path: str | Path = GCS_CONFIG_FILE) -> CommanderConfig:
    """Read the ``commander`` and ``failsafe`` sections of ``configs/gcs.yaml``.

    The ``commander`` section holds the :class:`FlightTaskConfig` fields and the
    commander's limits; ``failsafe`` the loss timeouts and actions (the data-link timeout
    is the link's, read by ``load_gcs_link_config``).

    Raises
    ------
    ConfigError
        Naming the file, key and bad value.
    """
    root = load_yaml(path)
    c = root.section("commander")
    f = root.section("failsafe")
    failsafe_keys = ("offboard_loss_timeout_s",)
    own = [k for k in config_keys(CommanderConfig) if k not in failsafe_keys]
    c.check_known(config_keys(FlightTaskConfig) + tuple(own))
    f.check_known(failsafe_keys + ("datalink_loss_timeout_s",) + config_keys(FailsafeConfig))
    tasks = FlightTaskConfig(**read_section(FlightTaskConfig, c, check_unknown=False))
    values = read_section(CommanderConfig, c, check_unknown=False)
    values.update({k: v for k, v in read_section(CommanderConfig, f, check_unknown=False).items()
                   if k in failsafe_keys})
    if values["takeoff_altitude_m"] > values["max_altitude_m"]:
        raise c.error("takeoff_altitude_m", values["takeoff_altitude_m"],
                      f"must not exceed max_altitude_m ({values['max_altitude_m']})")
    fs = read_section(FailsafeConfig, f, check_unknown=False)
    try:
        failsafe = FailsafeConfig(**fs)
    except ConfigError as exc:        # a cross-field rule: name the file and the key
        raise f.error(exc.key, fs.get(exc.key), exc.reason) from None
    return CommanderConfig(tasks=tasks, failsafe=failsafe, **values)


__all__ = ["CommanderConfig", "GCS_CONFIG_FILE", "load_commander_config"]
