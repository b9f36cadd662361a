"""The ground-station step of ``foldquad run``: fly a scenario's mission through the vehicle's
ground-station link (a thread of ``foldquad run``, on :mod:`foldquad.gcs`)."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from pathlib import Path


from foldquad_core.config import CONFIGS_DIR, ConfigError

# ======================================================================================
# The ground-station step
# ======================================================================================
#: MAV_CMD values that close a mission with a descent (its statistics end where they begin).
_LANDING_COMMANDS = (20, 21)  # NAV_RETURN_TO_LAUNCH, NAV_LAND
#: Wall-clock wait for the controller's first heartbeat (it builds its QPs first), s.
GCS_HEARTBEAT_TIMEOUT_S = 60.0
#: Rate asked for HEARTBEAT and EXTENDED_SYS_STATE (wall clock, the vehicle's cap): at
#: --speed max (~x30) the landing and the disarm are seen within ~0.6 s of simulation.
END_STATE_RATE_HZ = 50.0
#: Wall-clock wait for the disarm after the landing (the land detector needs 1 s of
#: simulation on the ground), s.
DISARM_TIMEOUT_S = 30.0


def resolve_mission_file(scenario) -> Path:
    """The scenario's ``mission:`` path: absolute, else under ``configs/``, else beside the scenario.

    Raises
    ------
    ConfigError
        Naming the scenario file and ``mission`` when no such file exists.
    """
    p = Path(scenario.mission)
    candidates = [p] if p.is_absolute() else [CONFIGS_DIR / p, Path(scenario.file).parent / p]
    for c in candidates:
        if c.is_file():
            return c
    raise ConfigError(scenario.file, "mission", scenario.mission,
                      "mission file not found (looked in " + ", ".join(str(c) for c in candidates) + ")")


@dataclass
class GroundStationOutcome:
    """What :func:`ground_station_step` did and saw (``summary["ground_station"]``).

    Vehicle times are simulation times (the vehicle stamps its telemetry with them); each
    is the newest stamp seen *before* the event's message arrived, so a lower bound.
    """

    ok: bool = False
    message: str = "not started"
    mission_file: str = ""
    items_total: int = 0
    items_reached: list[int] = field(default_factory=list)
    landed: bool = False
    holding: bool = False
    disarmed: bool = False
    disarmed_vehicle_time_s: float | None = None
    mission_start_vehicle_time_s: float | None = None
    landing_start_vehicle_time_s: float | None = None
    reached_vehicle_time_s: dict[int, float] = field(default_factory=dict)
    final_position_ned_m: list[float] | None = None
    wall_time_s: float = 0.0

    def as_dict(self) -> dict:
        return {"ok": self.ok, "message": self.message, "mission_file": self.mission_file,
                "items_total": self.items_total, "items_reached": self.items_reached,
                "landed": self.landed, "holding": self.holding, "disarmed": self.disarmed,
                "disarmed_vehicle_time_s": self.disarmed_vehicle_time_s,
                "mission_start_vehicle_time_s": self.mission_start_vehicle_time_s,
                "landing_start_vehicle_time_s": self.landing_start_vehicle_time_s,
                "reached_vehicle_time_s": {str(k): round(v, 3) for k, v in self.reached_vehicle_time_s.items()},
                "final_position_ned_m": self.final_position_ned_m, "wall_time_s": round(self.wall_time_s, 3)}


def ground_station_step(url: str, mission_path: Path, outcome: GroundStationOutcome, *, timeout_s: float,
                        log_path: Path, stop: threading.Event, signing_passphrase_file: Path | None = None,
                        mission_done: threading.Event | None = None) -> None:
    """Fly ``mission_path`` through the vehicle's ground-station link; fills ``outcome``.

    Runs in a thread of ``foldquad run`` (it starts no process). Its lines go to
    ``log_path`` (``gcs.log`` in the run folder). ``stop`` ends the wait early (the
    processes have finished). ``signing_passphrase_file``: sign the link with that key (the
    vehicle's), timestamps kept in memory only.
    processes have finished). ``mission_done`` is set once the mission is complete and
    the vehicle has landed and disarmed (``foldquad run`` then ends the simulation).
    """
    from foldquad.gcs import GcsError, VehicleLink, fly_mission
    from foldquad.gcs.mission_files import read_mission_file

    t0 = time.monotonic()
    with open(log_path, "w", encoding="utf-8") as logf:
        def log(line: str) -> None:
            logf.write(f"{time.monotonic() - t0:8.3f} {line}\n")
            logf.flush()

        outcome.mission_file = str(mission_path)
        try:
            items = list(read_mission_file(mission_path).items)
            outcome.items_total = len(items)
            signing = None
            if signing_passphrase_file is not None:
                from foldquad_core.signing import SigningState
                signing = SigningState.from_passphrase_file(signing_passphrase_file, persist=False)
            with VehicleLink(url, log=log, signing=signing) as link:
                log(f"waiting for the vehicle on {url}")
                link.wait_heartbeat(GCS_HEARTBEAT_TIMEOUT_S)
                # finer vehicle-time stamps of events: ATTITUDE carries time_boot_ms
                link.set_message_interval(30, 50.0)  # ATTITUDE
                # the end of the flight (landed, disarmed) is seen quickly at --speed max
                link.set_message_interval(0, END_STATE_RATE_HZ)     # HEARTBEAT
                link.set_message_interval(245, END_STATE_RATE_HZ)   # EXTENDED_SYS_STATE
                flight = fly_mission(link, items, timeout_s=timeout_s, log=log, stop=stop.is_set)
                tel = link.telemetry
                outcome.items_reached = list(flight.reached)
                outcome.landed, outcome.holding = flight.landed, flight.holding
                outcome.mission_start_vehicle_time_s = link.mission_start_vehicle_time_s
                outcome.reached_vehicle_time_s = dict(tel.reached_vehicle_time_s)
                if len(items) >= 2 and items[-1].command in _LANDING_COMMANDS:
                    outcome.landing_start_vehicle_time_s = tel.reached_vehicle_time_s.get(len(items) - 2)
                if flight.final_position_ned_m is not None:
                    outcome.final_position_ned_m = [round(v, 4) for v in flight.final_position_ned_m]
                outcome.ok = flight.last_item_reached and (flight.landed or flight.holding)
                if outcome.ok and flight.landed:
                    outcome.disarmed = wait_disarmed(link, DISARM_TIMEOUT_S, stop.is_set)
                    if outcome.disarmed:
                        outcome.disarmed_vehicle_time_s = link.telemetry.vehicle_time_s
                    log("disarmed" if outcome.disarmed else
                        f"still armed {DISARM_TIMEOUT_S:g} s after the landing")
                    if outcome.disarmed and mission_done is not None:
                        mission_done.set()
                if outcome.ok:
                    outcome.message = (f"mission complete: {len(flight.reached)}/{len(items)} items reached, "
                                       f"{'landed' if flight.landed else 'holding'}")
                else:
                    outcome.message = (f"mission not complete: items reached {list(flight.reached)} of "
                                       f"0..{len(items) - 1}" + (", link lost (the simulation ended? raise "
                                                                   "duration_s)" if flight.link_lost else ""))
        except (GcsError, ConfigError) as exc:
            outcome.message = f"ground station: {exc}"
            log(outcome.message)
        except Exception as exc:  # the thread must always report, never die silently
            outcome.message = f"ground station: unexpected {type(exc).__name__}: {exc}"
            log(outcome.message)
        outcome.wall_time_s = time.monotonic() - t0
        log(outcome.message)


def wait_disarmed(link, timeout_s: float, stop) -> bool:
    """Wait (wall clock) until the vehicle's HEARTBEAT says disarmed; True if it did."""
    from foldquad_core.mavlink2 import mavlink2

    deadline = time.monotonic() + timeout_s
    next_request = 0.0
    while time.monotonic() < deadline and not stop():
        if link.telemetry.heartbeats > 0 and not link.telemetry.armed:
            return True
        if time.monotonic() >= next_request:
            link.request_message_nowait(mavlink2.MAVLINK_MSG_ID_HEARTBEAT)
            next_request = time.monotonic() + 0.1
        link.recv(0.05)
    return link.telemetry.heartbeats > 0 and not link.telemetry.armed


def clip_formation_segments(segments: list[dict], end_s: float | None) -> list[dict]:
    """The formation segments of a run cut at the end of its evaluation window.

    A ground-station run's statistics stop where the final landing begins, but the
    controller records its segments to the end of the simulation; ``summary.json`` and the
    printout must show the segments of the window the numbers come from.

    Parameters
    ----------
    segments : list of dict
        ``{"name", "t_start_s", "t_end_s"}``, simulation s, in time order.
    end_s : float or None
        End of the window, simulation s (None: the run's end, segments unchanged).

    Returns
    -------
    list of dict
        New dicts: segments that start before ``end_s``, each ending at
        ``min(t_end_s, end_s)``.
    """
    if end_s is None:
        return [dict(seg) for seg in segments]
    return [dict(seg, t_end_s=min(float(seg["t_end_s"]), float(end_s)))
            for seg in segments if float(seg["t_start_s"]) < end_s]


def api_url(instance: int) -> str:
    """``udpin:`` URL of the port the vehicle sends API traffic to (configs/gcs.yaml ``links.api``)."""
    from firmware_model.mavlink.gcs_link import load_gcs_link_config
    cfg = load_gcs_link_config()
    api = next((lk for lk in cfg.links if lk.name == "api"), cfg.links[-1])
    host, port = api.remote(instance)
    return f"udpin:{host}:{port}"
