"""The HIL link's configuration (``configs/sitl.yaml`` ``link`` section), shared by both processes."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from foldquad_core.config import CONFIGS_DIR, ConfigError, Section, load_yaml
from foldquad_core.hil.codec import HilLinkScaling

#: Default link/simulator config file.
SITL_CONFIG_FILE = CONFIGS_DIR / "sitl.yaml"
@dataclass(frozen=True)
class LinkConfig:
    """The ``link`` section of ``configs/sitl.yaml`` (shared by both processes).

    Attributes
    ----------
    bind_address : str
        SITL server address (port 4560 + instance).
    hil_rate_hz : int
        HIL tick rate, Hz.
    connect_timeout_s, accept_timeout_s : float
        Controller connection retry window; SITL wait for the controller, s.
    spin_s : float
        Receive busy-poll before sleeping, s (``MavlinkStream(spin_s=)``).
    scaling : HilLinkScaling
        HIL_ACTUATOR_CONTROLS normalisation.
    file : str
        The file it came from (for messages).
    """

    bind_address: str
    hil_rate_hz: int
    connect_timeout_s: float
    accept_timeout_s: float
    spin_s: float
    scaling: HilLinkScaling
    file: str

    @property
    def tick_us(self) -> int:
        return 1_000_000 // self.hil_rate_hz


def load_link_config(path: str | Path = SITL_CONFIG_FILE) -> tuple[LinkConfig, Section]:
    """Read and validate the ``link`` section; returns it and the root section."""
    root = load_yaml(path)
    root.check_known(("link", "sitl"))
    sec = root.section("link")
    sec.check_known(("bind_address", "hil_rate_hz", "connect_timeout_s", "accept_timeout_s", "spin_s",
                     "scaling"))
    rate = sec.int("hil_rate_hz", 100, min=1, max=10_000)
    if 1_000_000 % rate:
        raise sec.error("hil_rate_hz", rate, "must divide 1 000 000 (whole microseconds per tick)")
    return LinkConfig(
        bind_address=sec.str("bind_address", "127.0.0.1"),
        hil_rate_hz=rate,
        connect_timeout_s=sec.float("connect_timeout_s", 30.0, min=0.0, min_exclusive=True),
        accept_timeout_s=sec.float("accept_timeout_s", 60.0, min=0.0, min_exclusive=True),
        spin_s=sec.float("spin_s", 0.0, min=0.0, max=0.1),
        scaling=HilLinkScaling.from_section(sec.section("scaling")),
        file=root.file,
    ), root


def check_scaling_against(link: LinkConfig, max_total_thrust_n: float, torque_limit_nm) -> None:
    """Both ends check that the link scaling matches the airframe and the attitude MPC.

    Raises
    ------
    ConfigError
        ``thrust_max_n`` ≠ 4 × motor maximum, or a ``torque_max_nm`` below the MPC's limit
        (commands inside the MPC's limit would be clamped by the SITL).
    """
    s = link.scaling
    if abs(s.thrust_max_n - max_total_thrust_n) > 1e-9:
        raise ConfigError(link.file, "link.scaling.thrust_max_n", s.thrust_max_n,
                          f"must equal 4 x motor_thrust_max_n of the airframe ({max_total_thrust_n} N)")
    for i, (t, lim) in enumerate(zip(s.torque_max_nm, torque_limit_nm)):
        if t + 1e-12 < float(lim):
            raise ConfigError(link.file, f"link.scaling.torque_max_nm[{i}]", t,
                              f"is below the attitude MPC's torque limit {float(lim)} N m")
