"""The lockstep tick's compute on each side of the hand-over, in one process, per tick.

    PYTHONPATH=. .venv/bin/python tools/lockstep_critical_path.py [--ticks N]

Flies the ``hover`` (``default`` controller, truth estimator, 10 ms actuator-bus latency: the
configuration of ``foldquad bench tick --estimator truth``) through the real framers but with no
socket and no second process: the SITL's batch is framed and parsed by the controller's framer,
``FcProcess.handle`` answers it (its ``send`` framing the reply), the SITL parses and applies
the reply and builds the next batch. Per tick, as CPU time of this thread (the machine's other
processes do not count), it prints the medians (µs) of

* ``fc_pre``: batch parsed → reply framed (what the SITL waits for in lockstep),
* ``fc_after``: the controller's work after its reply (overlaps the SITL's turn),
* ``sitl_crit``: reply parsed → next batch framed (what the controller waits for),
* ``crit``: ``fc_pre + sitl_crit``, the tick's critical path without the two hand-overs,
* ``sitl_ahead``: the part of ``sitl_crit`` a pipelined lockstep runs while the controller
  computes (the physics step and the next tick's messages, built and, since the SITL prepares
  them, framed: docs/mavlink.md, "Pipelined lockstep"),
* ``crit_pipelined``: ``crit - sitl_ahead``, the critical path when pipelined (this flight's
  10 ms bus latency makes it so in ``foldquad-sitl``).

Run it for two trees alternately (``PYTHONPATH=<tree>``) to compare them at the same load; on a
tree without ``MavlinkFramer(records=)`` it uses plain framers.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import statistics
import sys
import time

from foldquad.bench.tick import TickConfig
from foldquad_core.airframe import load_airframe
from foldquad_core.hil.link_config import load_link_config
from foldquad_core.hil.stream import MavlinkFramer
from foldquad_core.mavlink2 import mavlink2 as mav
from foldquad_core.scenario import load_scenario
from foldquad_sitl.sitl_process import SitlServer, load_sitl_config
from firmware_model.control.flight_controller import FlightController
from firmware_model.fc_process import FcProcess
from firmware_model.mission.scenario_driver import ScenarioDriver

#: Ticks left out at the start (take-off transient, first solves).
WARM_UP_TICKS = 200
FC_IDS = {mav.MAVLINK_MSG_ID_HEARTBEAT, mav.MAVLINK_MSG_ID_HIL_SENSOR, mav.MAVLINK_MSG_ID_ODOMETRY,
          mav.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS, mav.MAVLINK_MSG_ID_BATTERY_STATUS,
          mav.MAVLINK_MSG_ID_SYSTEM_TIME, mav.MAVLINK_MSG_ID_HIL_GPS, mav.MAVLINK_MSG_ID_VISION_POSITION_ESTIMATE}


def _framer(src_component: int, expected: set[int] | None = None, records: set[int] | None = None) -> MavlinkFramer:
    try:
        return MavlinkFramer(1, src_component, expected, records=records)
    except TypeError:   # a tree from before WireRecord
        return MavlinkFramer(1, src_component, expected)


def measure(ticks: int) -> dict[str, float]:
    """The per-tick medians (µs) of ``ticks`` lockstep ticks (the first WARM_UP_TICKS left out)."""
    config = TickConfig(estimator="truth")
    link, root = load_link_config()
    af = load_airframe()
    sc = dataclasses.replace(load_scenario("hover", af.formation_names), duration_s=ticks / link.hil_rate_hz + 1.0)
    sitl = SitlServer(link, load_sitl_config(root, link), sc, af, sc.seed, log=lambda text: None,
                      latency_ms=config.bus_latency_ms)
    ctrl = FlightController(af, config.tuning(), link.hil_rate_hz, sc.initial_formation)
    fc = FcProcess(ctrl, ScenarioDriver(sc, ctrl, log=lambda text: None), link.scaling, tick_us=link.tick_us)
    sitl_tx = _framer(25)
    sitl_rx = _framer(25, {mav.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS}, {mav.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS})
    fc_rx = _framer(1, FC_IDS, {mav.MAVLINK_MSG_ID_HIL_SENSOR, mav.MAVLINK_MSG_ID_ODOMETRY,
                                mav.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS})
    fc_tx = _framer(1)
    clock = time.thread_time_ns
    seg: dict[str, list[int]] = {"fc_pre": [], "fc_after": [], "sitl_crit": [], "sitl_ahead": []}
    batch = sitl_tx.encode_many(sitl._tick_wire(0))
    frames_ahead = hasattr(sitl, "_prepare")
    for k in range(ticks):
        sitl.tick = k
        sitl._after_send()
        sent: list = []

        def send(out: list) -> None:
            sent.append((fc_tx.encode_many(out), clock()))

        t0 = clock()
        fc.handle(fc_rx.feed(batch), time.perf_counter(), send)
        t1 = clock()
        reply, t_sent = sent[0]
        seg["fc_pre"].append(t_sent - t0)
        seg["fc_after"].append(t1 - t_sent)
        t2 = clock()
        sitl._handle(sitl_rx.feed(reply), k)
        if sitl._reply is None or sitl._reply_tick != k:
            raise SystemExit(f"tick {k}: no reply decoded")
        # the reply's command queued (due at t_k+1: the 10 ms bus), then the step and the next
        # tick's messages: the same physics as queueing after the step (tests/test_lockstep_pipeline.py)
        sitl._end_lockstep_tick(k, True, math.nan, stepped=True)
        t3 = clock()
        sitl._advance()
        wire = sitl._tick_wire(k + 1)
        t4 = clock()
        batch = sitl_tx.encode_many(wire)
        t5 = clock()
        seg["sitl_crit"].append(t5 - t2)
        # a SITL that frames the next batch ahead too (SitlServer._prepare) leaves only its write
        seg["sitl_ahead"].append((t5 if frames_ahead else t4) - t3)
    out = {name: statistics.median(v[WARM_UP_TICKS:]) * 1e-3 for name, v in seg.items()}
    out["crit"] = out["fc_pre"] + out["sitl_crit"]
    out["crit_pipelined"] = out["fc_pre"] + out["sitl_crit"] - out["sitl_ahead"]
    return {name: round(v, 1) for name, v in out.items()}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ticks", type=int, default=3000, help=f"ticks to fly (> {WARM_UP_TICKS}, the warm-up left out; "
                                                           "default 3000 = 30 s)")
    args = p.parse_args(argv)
    if args.ticks <= WARM_UP_TICKS:
        p.error(f"--ticks must exceed {WARM_UP_TICKS} (the warm-up), got {args.ticks}")
    print(json.dumps(measure(args.ticks)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
