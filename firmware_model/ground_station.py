"""The ground-station side of ``foldquad-fc`` assembled: commander, GCS link, failure injection, parameters.

``foldquad-fc`` without ``--scenario`` is flown from a ground station; this builds what that
needs from the process's options, so the process (:mod:`firmware_model.fc_process`) only
wires and drives it.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from foldquad_core.px4_vocabulary import Severity
from foldquad_core.signing import SigningState, is_loopback_host
from firmware_model.control.flight_controller import FlightController
from firmware_model.failure_injection import FailureInjectionConfig, FailureInjector
from firmware_model.mavlink.gcs_link import GcsLink, load_gcs_link_config
from firmware_model.mavlink.impaired_link import load_gcs_impairment, with_cli_spec
from firmware_model.mavlink.impairment import parse_impairment_spec
from firmware_model.mission.commander import Commander
from firmware_model.mission.commander_settings import GCS_CONFIG_FILE, load_commander_config
from firmware_model.mission.settings import load_mission_settings
from firmware_model.parameters import build_registry
from firmware_model.sensor_health import SensorHealthMonitor


class SimClock:
    """Simulation time, s: the newest HIL tick the controller answered (set by the process)."""

    def __init__(self) -> None:
        self.t_us = 0

    def __call__(self) -> float:
        return self.t_us * 1e-6


def build_ground_station(ctrl: FlightController, formation_names: Sequence[str],
                         args: argparse.Namespace) -> tuple[Commander, GcsLink, SimClock]:
    """Commander + GcsLink + failure injector + parameter registry for a run without a scenario.

    ``args`` are foldquad-fc's options (``--gcs-config``, ``--instance``, ``--realtime``,
    ``--seed``, ``--signing-passphrase-file``, ``--insecure``, ``--gcs-impairment``).
    Returns the commander, the link and the clock the process sets to each answered tick
    (the radios' clock in lockstep).

    Raises
    ------
    ValueError
        A non-loopback ``links.bind_host`` without signing (or ``--insecure``); ConfigError
        for a bad ``configs/gcs.yaml`` value.
    """
    def log(text: str) -> None:
        print(f"foldquad-fc: {text}", file=sys.stderr, flush=True)

    path = args.gcs_config or GCS_CONFIG_FILE
    settings = load_mission_settings()
    commander = Commander(ctrl, settings.home, load_commander_config(path), formation_names, log=log)
    link_config = load_gcs_link_config(path)
    signing = None
    if args.signing_passphrase_file is not None:
        signing = SigningState.from_passphrase_file(args.signing_passphrase_file)
        if signing.load_error:
            print(f"foldquad-fc: signing state {signing.load_error}", file=sys.stderr)
    elif not is_loopback_host(link_config.bind_host) and not args.insecure:
        raise ValueError(f"links.bind_host = {link_config.bind_host} is not a loopback address: anyone on the "
                         "network could command the vehicle; give --signing-passphrase-file FILE (or --insecure)")
    impairment = load_gcs_impairment(path, tuple(lc.name for lc in link_config.links))
    if args.gcs_impairment is not None:
        impairment = with_cli_spec(impairment, parse_impairment_spec(args.gcs_impairment))
    # the radios count simulation time in lockstep (the HIL_SENSOR clock), wall time in real time
    sim_clock = SimClock()
    gcs = GcsLink(commander, None, link_config, instance=args.instance,
                  limits=settings.limits, protocol_config=settings.protocol,
                  impairment=impairment if impairment.active else None,
                  impairment_clock=None if args.realtime else sim_clock, seed=args.seed, signing=signing)
    injector = FailureInjector(FailureInjectionConfig(), lambda text: commander.report(text, Severity.WARNING),
                               lambda: commander.t_s)
    commander.sensor_health = SensorHealthMonitor(report=lambda text: commander.report(
        text, Severity.CRITICAL if text.startswith("sensor failure") else Severity.INFO))
    gcs.failure_injector = injector
    gcs.registry = build_registry(ctrl, commander, gcs, injector)
    return commander, gcs, sim_clock


__all__ = ["SimClock", "build_ground_station"]
