"""Pipelined lockstep (foldquad_sitl/sitl_process.py, SitlServer.run_lockstep, sitl.lockstep_pipeline).

With an actuator delay of at least one tick the SITL steps t_k -> t_k+1 and builds tick k+1's
messages while the controller computes its reply to tick k. The checks: when it does so (the
delay's minimum against the tick), that it really steps before the reply comes, and that the
flight is the same, byte for byte, as one after the other.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from foldquad_core.airframe import load_airframe
from foldquad_core.config import ConfigError, Section
from foldquad_core.hil import codec as hc
from foldquad_core.hil.link_config import SITL_CONFIG_FILE, load_link_config
from foldquad_core.hil.stream import MavlinkFramer
from foldquad_core.messages import ActuatorCommand
from foldquad_core.scenario import load_scenario
from foldquad_sitl.sitl_process import SitlServer, load_sitl_config

mav = hc.mavlink2
TICKS = 150


def _server(pipeline: bool = True, duration_s: float = TICKS / 100, **kw) -> SitlServer:
    link, root = load_link_config(SITL_CONFIG_FILE)
    cfg = dataclasses.replace(load_sitl_config(root, link), lockstep_pipeline=pipeline)
    af = load_airframe()
    sc = dataclasses.replace(load_scenario("hover", af.formation_names), duration_s=duration_s)
    return SitlServer(link, cfg, sc, af, 5, log=lambda text: None, **kw)


class ScriptedController:
    """A stand-in for the controller's socket: it answers each batch's HIL_SENSOR with a command
    that changes every tick (so a command applied a tick early or late changes the plant), and
    records the framed batches and the plant's time whenever the SITL waits for a reply."""

    def __init__(self, sitl: SitlServer, leave_at_tick: int | None = None) -> None:
        self.sitl = sitl
        self.leave_at_tick = leave_at_tick
        self.framer = MavlinkFramer(1, 25)
        self.batches: list[bytes] = []
        self.waits: list[tuple[int, int]] = []   # (tick answered, plant time µs when the SITL asked)
        self.discarded = 0                         # prepared batches given back unsent
        self._due: list = []

    def send(self, *msgs) -> None:
        self._answer(self.framer.encode_many(list(msgs)), msgs)

    # MavlinkStream's prepared sends, on this framer: the frames (and their sequence numbers) are
    # made when the SITL prepares them, so a batch framed at the wrong moment changes the bytes
    def prepare(self, *msgs) -> tuple:
        return self.framer.encode_many(list(msgs)), msgs, self.framer._seq

    def send_prepared(self, prepared: tuple) -> None:
        data, msgs, seq_after = prepared
        assert self.framer._seq == seq_after, "something was framed between prepare and send"
        self._answer(data, msgs)

    def discard_prepared(self, prepared: tuple) -> None:
        self.framer._seq = (self.framer._seq - len(prepared[1])) & 0xFF
        self.discarded += 1

    def _answer(self, data: bytes, msgs) -> None:
        self.batches.append(data)
        for m in msgs:
            if type(m) is tuple and m[0] == mav.MAVLINK_MSG_ID_HIL_SENSOR:
                t_us = int(m[1][0])
                k = t_us // self.sitl.tick_us
                if k == self.leave_at_tick:   # the controller's goodbye instead of the reply
                    self._due.append(hc.encode_heartbeat(system_status=mav.MAV_STATE_POWEROFF))
                    continue
                cmd = ActuatorCommand(t_us, np.array([0.02 * math.sin(k / 7), -0.015 * math.cos(k / 5), 0.004]),
                                      11.0 + 2.0 * math.sin(k / 3), np.array([0.3, 0.5, 0.7, 0.9]), True)
                self._due.append(hc.encode_actuator_controls(cmd, self.sitl.link.scaling))

    def recv_messages(self, timeout_s: float) -> list:
        if self._due:
            m = self._due.pop(0)
            if type(m).id == mav.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS:
                self.waits.append((m.time_usec // self.sitl.tick_us, self.sitl.sim.time_us))
            return [m]
        return []


def _fly(sitl: SitlServer, leave_at_tick: int | None = None) -> ScriptedController:
    ctl = ScriptedController(sitl, leave_at_tick)
    sitl.stream = ctl
    sitl.run_lockstep()
    return ctl


@pytest.mark.parametrize("latency_ms, jitter_ms, realtime, config, expected", [
    (10.0, 0.0, False, True, True),     # exactly one tick (10 ms at 100 Hz): due at t_k+1 at the earliest
    (15.0, 5.0, False, True, True),     # 10-20 ms
    (15.0, 5.5, False, True, False),    # 9.5 ms at the shortest: it may act inside t_k -> t_k+1
    (5.0, 0.0, False, True, False),
    (None, 0.0, False, True, False),    # plain lockstep: the reply acts at t_k
    (10.0, 0.0, False, False, False),   # sitl.lockstep_pipeline: false
])
def test_pipelined_only_when_no_command_can_act_before_the_next_tick(latency_ms, jitter_ms, realtime, config,
                                                                     expected):
    sitl = _server(config, latency_ms=latency_ms, actuator_jitter_ms=jitter_ms)
    assert sitl.pipelines is expected


def test_pipelined_lockstep_steps_while_the_controller_computes_and_flies_the_same_bytes():
    # GIVEN the same SITL (seed, 10 ms +- 0 actuator latency) flown with and without the pipeline
    plain, piped = _fly(_server(False, latency_ms=10.0)), _fly(_server(True, latency_ms=10.0))
    # THEN without it the SITL asks for the reply to tick k with the plant still at t_k ...
    assert all(t_us == k * 10_000 for k, t_us in plain.waits)
    # ... and with it, from the tick after the first reply on, the plant is already at t_k+1
    assert piped.waits[0] == (0, 0)
    assert all(t_us == (k + 1) * 10_000 for k, t_us in piped.waits[1:]), piped.waits[:5]
    assert len(piped.waits) == len(plain.waits) == TICKS
    # AND every batch the controller got is the same, byte for byte (state, noise, motors, arms,
    # sensors: a command applied a tick early or late would change the plant from there on)
    assert len(piped.batches) == len(plain.batches) == TICKS
    first_diff = next((k for k, (a, b) in enumerate(zip(plain.batches, piped.batches)) if a != b), None)
    assert first_diff is None, f"batch {first_diff} differs"
    # and the plant ends in the same state after the same number of ticks
    assert piped.sitl.ticks_done == plain.sitl.ticks_done == TICKS
    assert piped.sitl.sim.truth_tuple() == plain.sitl.sim.truth_tuple()


def test_pipelined_with_jitter_and_sensor_latency_flies_the_same_bytes():
    # GIVEN drawn delays on both buses (10-20 ms to the actuators, 2-8 ms from the sensors)
    from foldquad_core.targets import LatencySpec
    kw = dict(latency_ms=15.0, actuator_jitter_ms=5.0, sensor_latency=LatencySpec(5.0, 3.0))
    plain, piped = _fly(_server(False, **kw)), _fly(_server(True, **kw))
    assert piped.sitl.pipelines and not plain.sitl.pipelines
    # THEN the same batches and the same delays drawn
    assert plain.batches == piped.batches
    assert plain.sitl.actuator_delays_us.mean == piped.sitl.actuator_delays_us.mean >= 10_000.0


def test_the_controller_leaving_ends_both_loops_after_the_same_whole_ticks():
    # GIVEN the controller says goodbye (HEARTBEAT MAV_STATE_POWEROFF) instead of answering tick 60
    plain = _fly(_server(False, latency_ms=10.0), leave_at_tick=60)
    piped = _fly(_server(True, latency_ms=10.0), leave_at_tick=60)
    # THEN both stop there: ticks 0-59 logged, tick 60's batch the last sent (the pipelined loop
    # had stepped to t_61 and built tick 61's batch, which is dropped, not sent)
    for ctl in (plain, piped):
        assert ctl.sitl.peer_left and ctl.sitl.ticks_done == 60
        assert len(ctl.batches) == 61
    assert plain.batches == piped.batches
    # the dropped batch 61 had been framed: its sequence numbers were given back, so the SITL's
    # next frame (its goodbye, on a real link) follows batch 60's as in the plain loop
    assert (piped.discarded, plain.discarded) == (1, 0)
    assert piped.framer._seq == plain.framer._seq


def test_lockstep_pipeline_must_be_a_boolean():
    link, root = load_link_config(SITL_CONFIG_FILE)
    raw = dict(root.data)
    raw["sitl"] = {**raw["sitl"], "lockstep_pipeline": "sometimes"}
    with pytest.raises(ConfigError, match=r"sitl\.lockstep_pipeline.*sometimes"):
        load_sitl_config(Section(raw, root.file), link)


def test_a_speed_change_while_running_paces_the_next_ticks_from_that_moment():
    # GIVEN a SITL flying at --speed max whose controller asks for real time while answering tick 40
    # (as SIGUSR1 does: foldquad-sitl's handler calls request_speed)
    import time
    sitl = _server(True, duration_s=0.8, latency_ms=10.0)
    ctl = ScriptedController(sitl)
    sent_at: list[float] = []
    answer = ctl._answer   # every batch sent, framed when sent or prepared before

    def timed_answer(data, msgs):
        sent_at.append(time.monotonic())
        if len(sent_at) == 41:
            sitl.request_speed(1.0, "test")
        answer(data, msgs)
    ctl._answer = timed_answer
    sitl.stream = ctl
    sitl.run_lockstep()
    # THEN ticks 0-40 went as fast as they could (40 ticks in far less than their 0.4 s of simulation)
    assert sent_at[40] - sent_at[0] < 0.3, sent_at[40] - sent_at[0]
    # and from tick 41 on each tick was due 10 ms after the one before, counted from tick 41: pacing
    # never sends early, so the 38 intervals to tick 79 take at least 0.38 s (less 1 ms of rounding)
    assert len(sent_at) == 80
    assert sent_at[79] - sent_at[41] >= 0.38 - 0.001, sent_at[79] - sent_at[41]
    # tick 41 itself is due at the change, not 0.41 s after the start (pacing from t = 0 at the
    # new speed would hold the flight ~0.35 s there, then race to catch up)
    assert sent_at[41] - sent_at[40] < 0.1, sent_at[41] - sent_at[40]
    assert sitl.speed_factor == 1.0
    assert sitl.speed_changes == [{"t_s": 0.41, "speed": "1", "by": "test"}]
    # and the flight is the one of a run at max all along (lockstep: pacing only spaces the ticks)
    same = _fly(_server(True, duration_s=0.8, latency_ms=10.0))
    assert ctl.batches == same.batches
