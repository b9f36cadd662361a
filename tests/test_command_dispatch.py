"""firmware_model/mavlink/command_dispatch.py: CommandDispatcher without a socket.

COMMAND_LONG / COMMAND_INT messages are handed to ``on_command`` and the COMMAND_ACKs and
STATUSTEXTs it queues are read back from the ``send`` / ``statustext`` callbacks.
"""

from __future__ import annotations

import math

import pytest

from foldquad_core.airframe import load_airframe
from foldquad_core.constants import MAV_CMD_FORMATION
from foldquad_core.px4_vocabulary import MavResult
from firmware_model.control.flight_controller import ControllerTuning, FlightController
from firmware_model.mavlink.command_dispatch import CommandDispatcher
from firmware_model.mavlink.gcs_link_config import GcsLinkConfig
from firmware_model.mavlink.mission_protocol import MissionProtocol, mavlink2
from firmware_model.mavlink.telemetry_streams import TelemetryStreams
from firmware_model.mission.commander import Commander
from firmware_model.mission.commander_settings import load_commander_config
from firmware_model.mission.settings import load_mission_settings

mav_ = mavlink2
GCS = mav_.MAVLink(None, srcSystem=255, srcComponent=190)   # the asking ground station


class Rig:
    """A commander and a dispatcher whose replies are recorded (endpoint "ep")."""

    def __init__(self, dedupe_window_s: float = 5.0) -> None:
        af = load_airframe()
        self.commander = Commander(FlightController(af, ControllerTuning.load(), 100, "X"),
                                   load_mission_settings().home, load_commander_config(), af.formation_names)
        self.now = 100.0
        mav = mav_.MAVLink(None, srcSystem=1, srcComponent=1)
        protocol = MissionProtocol(mav, home=self.commander.home, formation_names=af.formation_names)
        config = GcsLinkConfig(links=(), stream_rates_hz={"heartbeat": 1.0, "attitude": 10.0},
                               dedupe_window_s=dedupe_window_s)
        self.telemetry = TelemetryStreams(mav, self.commander, protocol, instance=0,
                                          rates_hz=config.stream_rates_hz, max_rate_hz=config.max_stream_rate_hz,
                                          now_s=self.now)
        self.counters = {"commands": 0, "commands_deduplicated": 0, "unsupported_commands": 0}
        self.sent: list = []
        self.texts: list[str] = []
        self.dispatcher = CommandDispatcher(self.commander, protocol, self.telemetry, mav, config, self.counters,
                                            send=lambda ep, m: self.sent.append((ep, m)),
                                            statustext=lambda ep, text, sev: self.texts.append(text),
                                            clock=lambda: self.now)

    def long(self, cmd: int, *params: float, confirmation: int = 0):
        """Send COMMAND_LONG; return the COMMAND_ACK it got."""
        p = list(params) + [0.0] * (7 - len(params))
        return self._ask(GCS.command_long_encode(1, 1, cmd, confirmation, *p))

    def int_(self, cmd: int, frame: int, p1_4=(0.0, 0.0, 0.0, 0.0), x: int = 0, y: int = 0, z: float = 0.0):
        return self._ask(GCS.command_int_encode(1, 1, frame, cmd, 0, 0, *p1_4, x, y, z))

    def _ask(self, msg):
        # what a received message looks like: packed and parsed back (source ids set)
        parsed = mav_.MAVLink(None).parse_char(msg.pack(GCS))
        before = len(self.sent)
        self.dispatcher.on_command("ep", parsed, self.now)
        acks = [m for ep, m in self.sent[before:] if m.get_type() == "COMMAND_ACK"]
        assert len(acks) == 1 and all(ep == "ep" for ep, _ in self.sent[before:])
        return acks[0]


def test_an_unknown_command_is_unsupported_and_counted():
    rig = Rig()
    ack = rig.long(4242, 1.0)
    assert ack.command == 4242 and ack.result == MavResult.UNSUPPORTED
    # the ack goes back to the asker's system and component
    assert (ack.target_system, ack.target_component) == (255, 190)
    assert rig.counters == {"commands": 1, "commands_deduplicated": 0, "unsupported_commands": 1}
    assert rig.texts == ["command 4242 is not supported"]


@pytest.mark.parametrize("bad", [math.inf, -math.inf])
def test_an_infinite_parameter_is_denied_before_the_command_sees_it(bad):
    rig = Rig()
    ack = rig.long(mav_.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, bad)
    assert ack.result == MavResult.DENIED
    assert rig.texts == [f"command {mav_.MAV_CMD_NAV_TAKEOFF}: param7 = {bad} (must be finite or NaN)"]
    assert not rig.commander.armed


def test_nan_where_a_number_is_needed_is_denied_naming_the_parameter():
    rig = Rig()
    # ARM_DISARM param1 NaN: neither arm nor disarm
    assert rig.long(mav_.MAV_CMD_COMPONENT_ARM_DISARM, math.nan).result == MavResult.DENIED
    assert "ARM_DISARM param1 = nan" in rig.texts[-1]
    # the formation index NaN
    assert rig.long(MAV_CMD_FORMATION, math.nan).result == MavResult.DENIED
    assert "formation index nan" in rig.texts[-1]
    # SET_MESSAGE_INTERVAL with a NaN interval
    assert rig.long(mav_.MAV_CMD_SET_MESSAGE_INTERVAL, mav_.MAVLINK_MSG_ID_ATTITUDE, math.nan).result \
        == MavResult.DENIED
    assert rig.texts[-1] == "SET_MESSAGE_INTERVAL: parameters must be finite"
    assert not rig.commander.armed and rig.counters["unsupported_commands"] == 0


def test_a_retransmission_is_answered_from_memory_not_executed_again():
    rig = Rig()
    first = rig.long(mav_.MAV_CMD_SET_MESSAGE_INTERVAL, mav_.MAVLINK_MSG_ID_ATTITUDE, 40_000)   # 25 Hz
    assert first.result == MavResult.ACCEPTED and rig.telemetry.streams["attitude"].rate_hz == 25.0
    rig.telemetry.streams["attitude"].rate_hz = 3.0      # changed since: a re-execution would set 25 again
    # WHEN the same command comes again with confirmation 1 within the 5 s window
    rig.now += 1.0
    again = rig.long(mav_.MAV_CMD_SET_MESSAGE_INTERVAL, mav_.MAVLINK_MSG_ID_ATTITUDE, 40_000, confirmation=1)
    # THEN the earlier result is sent and nothing is executed
    assert again.result == MavResult.ACCEPTED and rig.telemetry.streams["attitude"].rate_hz == 3.0
    assert rig.counters["commands_deduplicated"] == 1
    # outside the window (5 s) it runs again
    rig.now += 5.5
    rig.long(mav_.MAV_CMD_SET_MESSAGE_INTERVAL, mav_.MAVLINK_MSG_ID_ATTITUDE, 40_000, confirmation=2)
    assert rig.telemetry.streams["attitude"].rate_hz == 25.0 and rig.counters["commands_deduplicated"] == 1


def test_set_message_interval_sets_caps_disables_and_restores_a_stream():
    rig = Rig()
    att = rig.telemetry.streams["attitude"]
    # 1 ms asks 1000 Hz: capped at the link's max_stream_rate_hz (50 Hz by default)
    assert rig.long(mav_.MAV_CMD_SET_MESSAGE_INTERVAL, mav_.MAVLINK_MSG_ID_ATTITUDE, 1000).result == MavResult.ACCEPTED
    assert att.rate_hz == 50.0
    assert rig.long(mav_.MAV_CMD_SET_MESSAGE_INTERVAL, mav_.MAVLINK_MSG_ID_ATTITUDE, -1).result == MavResult.ACCEPTED
    assert att.rate_hz == 0.0                              # -1: off
    assert rig.long(mav_.MAV_CMD_SET_MESSAGE_INTERVAL, mav_.MAVLINK_MSG_ID_ATTITUDE, 0).result == MavResult.ACCEPTED
    assert att.rate_hz == 10.0                             # 0: the configured default
    # HEARTBEAT cannot be switched off; a message that is no stream is refused
    assert rig.long(mav_.MAV_CMD_SET_MESSAGE_INTERVAL, mav_.MAVLINK_MSG_ID_HEARTBEAT, -1).result == MavResult.DENIED
    assert rig.texts[-1] == "HEARTBEAT cannot be disabled"
    assert rig.long(mav_.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000).result == MavResult.DENIED
    assert rig.texts[-1] == "message 9999 is not a stream of this vehicle"


def test_request_message_sends_the_message_or_says_why_not():
    rig = Rig()
    ack = rig.long(mav_.MAV_CMD_REQUEST_MESSAGE, mav_.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack.result == MavResult.ACCEPTED
    assert [m.get_type() for _, m in rig.sent] == ["AUTOPILOT_VERSION", "COMMAND_ACK"]
    # ATTITUDE before any estimate: no data yet
    assert rig.long(mav_.MAV_CMD_REQUEST_MESSAGE, mav_.MAVLINK_MSG_ID_ATTITUDE).result \
        == MavResult.TEMPORARILY_REJECTED


def test_command_int_with_an_unsupported_frame_is_denied_naming_it():
    rig = Rig()
    ack = rig.int_(mav_.MAV_CMD_DO_REPOSITION, mav_.MAV_FRAME_BODY_FRD, (-1.0, 0.0, 0.0, math.nan), 10, 10, 5.0)
    assert ack.result == MavResult.DENIED
    assert rig.texts[-1].startswith(f"REPOSITION: frame {mav_.MAV_FRAME_BODY_FRD} is not supported")


def test_formation_command_out_of_range_and_actuator_command_in_switching_mode_are_denied():
    rig = Rig()
    # four formations (X, H, Y, T): index 4 does not exist
    assert rig.long(MAV_CMD_FORMATION, 4).result == MavResult.DENIED
    assert rig.texts[-1].startswith("formation index 4.0 must be 0..3 (X, H, Y, T)")
    # DO_SET_ACTUATOR: arbitrary arm angles need the LPV model, the shipped mode is switching
    assert rig.long(mav_.MAV_CMD_DO_SET_ACTUATOR, 0.5, 0.5, 0.5, 0.5, math.nan, math.nan, 0).result \
        == MavResult.DENIED
    assert "LPV" in rig.texts[-1]
    # a value outside [-1, 1] is named
    assert rig.long(mav_.MAV_CMD_DO_SET_ACTUATOR, 1.5, math.nan, math.nan, math.nan, math.nan, math.nan, 0).result \
        == MavResult.DENIED
    assert rig.texts[-1].startswith("param1 = 1.5")


def test_inject_failure_without_an_injector_is_unsupported():
    rig = Rig()
    assert rig.long(mav_.MAV_CMD_INJECT_FAILURE, 1, 1, 0).result == MavResult.UNSUPPORTED
    assert rig.texts[-1] == "failure injection is not available on this link"
