"""Configuration of the ground-station link: ``configs/gcs.yaml`` → :class:`GcsLinkConfig`.

The ``links`` (UDP ports of the GCS and API sockets), ``identity`` (system/component id),
``streams`` (default telemetry rates and per-poll caps), ``commands`` (dedupe window,
progress interval) and ``failsafe`` (data-link loss timeout) sections; the ``commander``
section is read by :func:`firmware_model.mission.commander_settings.load_commander_config`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from foldquad_core.config import load_yaml
from foldquad_core.tunables import read_section, tunable, validate
from firmware_model.mission.commander_settings import GCS_CONFIG_FILE
from firmware_model.mavlink.telemetry_streams import STREAM_MESSAGE_IDS


@dataclass(frozen=True)
class UdpLinkConfig:
    """One UDP link.

    Attributes
    ----------
    name : str
    local_port_base : int
        Local port = this + instance (0 = any free port, for tests).
    remote_host : str
    remote_port_base : int
        Default destination port (+ instance if ``remote_port_per_instance``).
    remote_port_per_instance : bool
    """

    name: str
    local_port_base: int
    remote_host: str
    remote_port_base: int
    remote_port_per_instance: bool

    def local_port(self, instance: int) -> int:
        return 0 if self.local_port_base == 0 else self.local_port_base + instance

    def remote(self, instance: int) -> tuple[str, int]:
        return (self.remote_host, self.remote_port_base + (instance if self.remote_port_per_instance else 0))


@dataclass(frozen=True)
class GcsLinkConfig:
    """Validated ``configs/gcs.yaml`` (links, identity, streams, commands, failsafe timeout).

    Attributes
    ----------
    links : tuple of UdpLinkConfig
    bind_host : str
    system_id, component_id : int
    stream_rates_hz : dict
        Stream key (see :data:`STREAM_MESSAGE_IDS`) → default rate, Hz.
    max_stream_rate_hz : float
    max_sends_per_poll, max_receives_per_poll : int
    max_queue : int
        Most replies waiting to be sent; beyond it replies are dropped (counted).
    param_values_per_poll : int
        PARAM_VALUEs of a PARAM_REQUEST_LIST queued per poll.
    max_peers_per_link : int
        Remote addresses with their own parser per link (the least recently heard is forgotten).
    dedupe_window_s : float
        Wall time within which a resent command is answered without executing again, s.
    progress_interval_s : float
        Shortest wall time between two IN_PROGRESS acks of one command, s.
    datalink_loss_timeout_s : float
        No ground-station heartbeat for this long (wall time) = data link lost, s.
    max_dedupe_entries : int
        Commands remembered for retransmission answers (the oldest is forgotten).
    rebuild_min_interval_s : float
        Shortest wall time between two solver-rebuilding PARAM_SETs, s.
    """

    links: tuple[UdpLinkConfig, ...]
    bind_host: str = "127.0.0.1"
    system_id: int = 1
    component_id: int = 1
    stream_rates_hz: dict = field(default_factory=dict)
    max_stream_rate_hz: float = 50.0
    max_sends_per_poll: int = 64
    max_receives_per_poll: int = 64
    dedupe_window_s: float = 5.0
    progress_interval_s: float = 0.25
    datalink_loss_timeout_s: float = tunable(10.0, unit="s", min=1.0, max=600.0, param="COM_DL_LOSS_T",
                                             description="data link loss: no ground-station heartbeat for "
                                                         "this long (wall time)")
    max_queue: int = 256
    param_values_per_poll: int = 16
    max_peers_per_link: int = 16
    max_dedupe_entries: int = 256
    rebuild_min_interval_s: float = 0.5

    def __post_init__(self) -> None:
        validate(self)


def load_gcs_link_config(path: str | Path = GCS_CONFIG_FILE) -> GcsLinkConfig:
    """Read the link part of ``configs/gcs.yaml``.

    Raises
    ------
    ConfigError
        Naming the file, key and bad value.
    """
    root = load_yaml(path)
    # "impairment" (emulated radios) is read by firmware_model.mavlink.impaired_link.load_gcs_impairment
    root.check_known(("links", "identity", "streams", "commands", "failsafe", "commander", "impairment"))
    ls = root.section("links")
    ls.check_known(("bind_host", "gcs", "api", "max_peers_per_link"))
    links = []
    for name in ("gcs", "api"):
        s = ls.section(name)
        s.check_known(("local_port_base", "remote_host", "remote_port_base", "remote_port_per_instance"))
        links.append(UdpLinkConfig(name, s.int("local_port_base", min=0, max=65000), s.str("remote_host"),
                                   s.int("remote_port_base", min=1, max=65000),
                                   s.bool("remote_port_per_instance")))
    ident = root.section("identity")
    ident.check_known(("system_id", "component_id"))
    st = root.section("streams")
    keys = tuple(f"{k}_hz" for k in STREAM_MESSAGE_IDS)
    st.check_known(keys + ("max_stream_rate_hz", "max_sends_per_poll", "max_receives_per_poll", "max_queue",
                           "param_values_per_poll"))
    max_rate = st.float("max_stream_rate_hz", 50.0, min=1.0, max=1000.0)
    rates = {k: st.float(f"{k}_hz", 1.0 if k == "heartbeat" else 0.0, min=0.0, max=max_rate)
             for k in STREAM_MESSAGE_IDS}
    if rates["heartbeat"] <= 0.0:
        raise st.error("heartbeat_hz", rates["heartbeat"], "must be > 0 (clients treat silence as link loss)")
    cm = root.section("commands")
    cm.check_known(("dedupe_window_s", "progress_interval_s", "max_dedupe_entries", "rebuild_min_interval_s"))
    fs = root.section("failsafe")
    return GcsLinkConfig(
        links=tuple(links), bind_host=ls.str("bind_host", "127.0.0.1"),
        system_id=ident.int("system_id", 1, min=1, max=255), component_id=ident.int("component_id", 1, min=1, max=255),
        stream_rates_hz=rates, max_stream_rate_hz=max_rate,
        max_sends_per_poll=st.int("max_sends_per_poll", 64, min=1, max=10000),
        max_receives_per_poll=st.int("max_receives_per_poll", 64, min=1, max=10000),
        dedupe_window_s=cm.float("dedupe_window_s", 5.0, min=0.0, min_exclusive=True, max=600.0),
        progress_interval_s=cm.float("progress_interval_s", 0.25, min=0.0, max=60.0),
        datalink_loss_timeout_s=read_section(GcsLinkConfig, fs, check_unknown=False)["datalink_loss_timeout_s"],
        max_queue=st.int("max_queue", 256, min=16, max=100000),
        param_values_per_poll=st.int("param_values_per_poll", 16, min=1, max=10000),
        max_peers_per_link=ls.int("max_peers_per_link", 16, min=1, max=4096),
        max_dedupe_entries=cm.int("max_dedupe_entries", 256, min=1, max=100000),
        rebuild_min_interval_s=cm.float("rebuild_min_interval_s", 0.5, min=0.0, max=60.0))


__all__ = ["GcsLinkConfig", "UdpLinkConfig", "load_gcs_link_config"]
