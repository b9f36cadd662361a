"""``foldquad bench gcs-link``: missions through emulated radios on the ground-station link.

The vehicle runs in this process (Simulator + FlightController + Commander, its
:class:`~firmware_model.mavlink.gcs_link.GcsLink` polled after every 10 ms tick, paced to the
wall clock) and the ground station is the project's pymavlink client
(:class:`foldquad.gcs.VehicleLink`) in a thread, on the GCS link's default remote. The radios
count wall time here (as ``foldquad-fc --realtime``), so a 50 ms latency is 50 ms for the
client's timeouts too. For each link spec it uploads a 20-item mission, downloads it and
compares, and prints the transfer times, what the radios did (per direction: offered,
lost, queue drops, duplicated, reordered) and the telemetry multiplier. The last row is the
same 9600-baud link *without* replies first (telemetry may fill the radio's queue, streams
unscaled): the reason the vehicle fits its telemetry to a capped link.
"""

from __future__ import annotations

import dataclasses
import json
import math
import socket
import threading
import time

import numpy as np

from foldquad.gcs import GcsError, VehicleLink, mission_result_name
from firmware_model.mission.settings import load_mission_settings
from foldquad_core.airframe import load_airframe
from foldquad_sitl.simulator import Simulator, SimulatorConfig
from firmware_model.control.flight_controller import ControllerTuning, FlightController
from firmware_model.mavlink.gcs_link import GcsLink, UdpLinkConfig, load_gcs_link_config
from firmware_model.mavlink.impaired_link import GcsImpairmentConfig, TelemetryBudget
from firmware_model.mavlink.impairment import LinkImpairmentConfig, parse_impairment_spec
from firmware_model.mission.commander import Commander
from firmware_model.mission.commander_settings import load_commander_config
from firmware_model.mission.items import RawMissionItem
from firmware_model.parameters import build_registry

LOCAL_NED, TAKEOFF, WAYPOINT, LAND = 1, 22, 16, 21


def _free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def twenty_items() -> list[RawMissionItem]:
    items = [RawMissionItem(0, LOCAL_NED, TAKEOFF, z=-2.0)]
    for i in range(1, 19):
        a = 2.0 * math.pi * i / 18.0
        items.append(RawMissionItem(i, LOCAL_NED, WAYPOINT, param2=0.15, param4=math.nan,
                                    x=round(3.0 * math.cos(a), 3), y=round(3.0 * math.sin(a), 3), z=-2.0))
    # LOCAL_NED x/y travel as int32 (m x 1e4): no NaN "here"; land at the origin
    items.append(RawMissionItem(19, LOCAL_NED, LAND, param4=math.nan, x=0.0, y=0.0))
    return items


def same_items(a: list[RawMissionItem], b: list[RawMissionItem]) -> bool:
    # float32 on the wire: compare to 1e-6 relative, NaN = NaN
    def eq(x: float, y: float) -> bool:
        return (math.isnan(x) and math.isnan(y)) or math.isclose(x, y, rel_tol=1e-6, abs_tol=1e-6)
    return len(a) == len(b) and all(
        p.seq == q.seq and p.frame == q.frame and p.command == q.command and p.autocontinue == q.autocontinue
        and all(eq(x, y) for x, y in zip(p.params(), q.params())) for p, q in zip(a, b))


class Vehicle:
    """The vehicle in process with impaired GCS links; ``gcs_port`` is where it sends."""

    def __init__(self, spec: str, *, budget: TelemetryBudget = TelemetryBudget(), seed: int = 0,
                 clock=time.monotonic, impairment_clock=None) -> None:
        af = load_airframe()
        self.sim = Simulator(af, SimulatorConfig(), np.random.default_rng(3), "X")
        self.ctrl = FlightController(af, ControllerTuning.load(), 100, "X")
        settings = load_mission_settings()
        self.com = Commander(self.ctrl, settings.home, load_commander_config(), af.formation_names)
        self.gcs_port, self.api_port = _free_udp_port(), _free_udp_port()
        cfg = dataclasses.replace(load_gcs_link_config(), links=(
            UdpLinkConfig("gcs", 0, "127.0.0.1", self.gcs_port, False),
            UdpLinkConfig("api", 0, "127.0.0.1", self.api_port, False)))
        s = parse_impairment_spec(spec)
        imp = GcsImpairmentConfig({"gcs": LinkImpairmentConfig(s, s), "api": LinkImpairmentConfig()}, budget)
        self.link = GcsLink(self.com, None, cfg, limits=settings.limits, protocol_config=settings.protocol,
                            clock=clock, impairment=imp, impairment_clock=impairment_clock, seed=seed)
        self.link.registry = build_registry(self.ctrl, self.com, self.link)

    def tick(self) -> None:
        sim, com, ctrl = self.sim, self.com, self.ctrl
        t = sim.time_s
        est, act = sim.estimate(), sim.actuator_status()
        com.observe(est, act, None)
        com.before_tick(t)
        sim.apply(ctrl.step(est, act))
        com.after_tick(t)
        sim.advance(sim.config.steps_per_tick)
        self.link.poll()

    def serve(self, done: threading.Event, timeout_s: float) -> None:
        """Tick at 100 Hz of wall time until ``done`` or the timeout."""
        t_end = time.monotonic() + timeout_s
        while not done.is_set() and time.monotonic() < t_end:
            t0 = time.monotonic()
            self.tick()
            time.sleep(max(0.0, 0.01 - (time.monotonic() - t0)))

    def close(self) -> None:
        self.link.close()


def transfer(vehicle: Vehicle, items: list[RawMissionItem], timeout_s: float = 60.0) -> dict:
    """Upload then download ``items`` with VehicleLink while the vehicle runs; timings and results."""
    out: dict = {}
    done = threading.Event()

    def client() -> None:
        try:
            with VehicleLink(f"udpin:127.0.0.1:{vehicle.gcs_port}", log=lambda line: None) as gcs:
                gcs.wait_heartbeat(10.0)
                t0 = time.monotonic()
                out["upload_result"] = gcs.upload_mission(items)
                out["upload_s"] = time.monotonic() - t0
                t1 = time.monotonic()
                out["downloaded"] = gcs.download_mission()
                out["download_s"] = time.monotonic() - t1
        except Exception as exc:  # noqa: BLE001 - reported by the test
            out["error"] = repr(exc)
            out["exit_code"] = exc.exit_code if isinstance(exc, GcsError) else None   # None: not the link's answer
        finally:
            done.set()

    th = threading.Thread(target=client, daemon=True)
    th.start()
    vehicle.serve(done, timeout_s)
    th.join(5.0)
    return out



#: The benchmark's links: (label, spec, budget).
CASES = (
    ("perfect", "none", TelemetryBudget()),
    ("lossy", "loss=0.1,latency_ms=50", TelemetryBudget()),
    ("issue radio", "baud=57600,loss=0.1,latency_ms=50", TelemetryBudget()),
    ("bad radio", "loss=0.3,latency_ms=100,jitter_ms=50,dup=0.05,reorder=0.05,baud=57600", TelemetryBudget()),
    ("9600 baud", "baud=9600", TelemetryBudget()),
    ("9600, no priority", "baud=9600", TelemetryBudget(telemetry_share=1.0, telemetry_backlog_ms=10_000.0,
                                                        min_rate_mult=1.0)),
)


def bench_case(label: str, spec: str, budget: TelemetryBudget, seed: int = 1) -> dict:
    v = Vehicle(spec, budget=budget, seed=seed)
    items = twenty_items()
    try:
        res = transfer(v, items, timeout_s=120.0)
        imp = v.link.impairment_summary()
    finally:
        v.close()
    row = {"label": label, "spec": spec, "error": res.get("error"), "upload_result": res.get("upload_result"),
           "upload_s": round(res["upload_s"], 2) if "upload_s" in res else None,
           "download_s": round(res["download_s"], 2) if "download_s" in res else None,
           "intact": "downloaded" in res and res.get("upload_result") == 0 and same_items(res["downloaded"], items)}
    if imp is not None:
        g = imp["gcs"]
        row["to_gcs"] = {k: g["to_gcs"][k] for k in ("offered", "dropped_loss", "dropped_queue", "duplicated",
                                                     "reordered")}
        row["from_gcs"] = {k: g["from_gcs"][k] for k in ("offered", "dropped_loss", "duplicated", "reordered")}
        row["rate_mult_min"] = g["telemetry"]["rate_mult_min"]
    return row


def run_bench(json_output: bool = False) -> list[dict]:
    rows = []
    if not json_output:
        print("foldquad bench gcs-link: a 20-item mission up and down through an emulated radio (wall time)")
        print("| link | spec | upload (s) | result | download (s) | intact | to GCS: sent / lost / queue drop / dup "
              "/ reord | from GCS: sent / lost / dup / reord | telemetry mult (min) |")
        print("|---|---|---|---|---|---|---|---|---|", flush=True)
    for label, spec, budget in CASES:
        r = bench_case(label, spec, budget)
        rows.append(r)
        if not json_output:
            t, f = r.get("to_gcs"), r.get("from_gcs")
            tcol = "-" if t is None else "{offered} / {dropped_loss} / {dropped_queue} / {duplicated} / {reordered}".format(**t)
            fcol = "-" if f is None else "{offered} / {dropped_loss} / {duplicated} / {reordered}".format(**f)
            up = r["upload_s"] if r["error"] is None else f"failed: {r['error'][:60]}"
            result = "-" if r["upload_result"] is None else mission_result_name(r["upload_result"])
            print(f"| {label} | `{spec}` | {up} | {result} | {r['download_s']} | {'yes' if r['intact'] else 'NO'} | {tcol} "
                  f"| {fcol} | {r.get('rate_mult_min', 1.0)} |", flush=True)
    if json_output:
        print(json.dumps(rows, indent=2))
    return rows


__all__ = ["CASES", "Vehicle", "bench_case", "run_bench", "same_items", "transfer", "twenty_items"]
