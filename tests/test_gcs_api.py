"""The client API the tools/ scripts are written on (foldquad.gcs.client) keeps its shape through
the split into transport and plugins: every VehicleLink method with its signature, and each
forwarding method hands its arguments to the plugin method of the same name unchanged."""

from __future__ import annotations

import inspect
import socket

import pytest

from foldquad.gcs import client
from foldquad.gcs.actions import Action
from foldquad.gcs.mission_following import MissionFollower
from foldquad.gcs.mission_transfer import MissionTransfer
from foldquad.gcs.params import Params
from foldquad.gcs.telemetry_waits import TelemetryWaits

#: inspect.signature of every public VehicleLink method, as the API was before the split
#: (foldquad/gcs/client.py, one class, at 6f986df).
VEHICLE_LINK_SIGNATURES = {
    '__enter__': '(self) -> "\'VehicleLink\'"',
    '__exit__': "(self, *exc: 'object') -> 'None'",
    '__init__': "(self, url: 'str' = 'udpin:127.0.0.1:14550', *, target_system: 'int' = 1, target_component: 'int' = 1, source_system: 'int' = 255, source_component: 'int' = 190, timing: 'LinkTiming' = LinkTiming(heartbeat_timeout_s=10.0, command_timeout_s=1.0, command_retries=3, mission_timeout_s=1.5, mission_item_timeout_s=0.5, mission_retries=5, progress_stall_s=5.0, param_timeout_s=1.0, param_retries=3, link_lost_s=5.0), log: 'Callable[[str], None] | None' = None, signing: 'SigningState | None' = None) -> 'None'",
    'arm': "(self, *, force: 'bool' = False) -> 'CommandAck'",
    'clear_mission': "(self, *, mission_type: 'int' = 0) -> 'int'",
    'close': "(self) -> 'None'",
    'command': "(self, command: 'int', params: 'Sequence[float]' = (), *, final_timeout_s: 'float | None' = None, on_progress: 'Callable[[int], None] | None' = None) -> 'CommandAck'",
    'command_int': "(self, command: 'int', frame: 'int', params: 'Sequence[float]', x: 'int', y: 'int', z: 'float', *, final_timeout_s: 'float | None' = None, on_progress: 'Callable[[int], None] | None' = None) -> 'CommandAck'",
    'disarm': "(self, *, force: 'bool' = False) -> 'CommandAck'",
    'download_mission': "(self, *, mission_type: 'int' = 0) -> 'list[RawMissionItem]'",
    'follow_mission': "(self, last_seq: 'int', *, timeout_s: 'float', end_on_hold: 'bool' = True, on_event: 'Callable[[str], None] | None' = None, stop: 'Callable[[], bool] | None' = None) -> 'MissionFlight'",
    'goto': "(self, north_m: 'float', east_m: 'float', altitude_m: 'float', *, speed_m_s: 'float | None' = None) -> 'CommandAck'",
    'hold': "(self) -> 'CommandAck'",
    'home_amsl_m': "(self) -> 'float | None'",
    'land': "(self) -> 'CommandAck'",
    'param_get': "(self, name: 'str') -> 'ParamValue'",
    'param_list': "(self) -> 'list[ParamValue]'",
    'param_set': "(self, name: 'str', value: 'float') -> 'tuple[ParamValue, ParamValue]'",
    'record_actuators': "(self, duration_s: 'float', *, timeout_s: 'float') -> 'list[ActuatorSample]'",
    'recv': "(self, timeout_s: 'float') -> 'Any | None'",
    'request_message': "(self, message_id: 'int', msg_type: 'str', timeout_s: 'float' = 1.0) -> 'Any | None'",
    'request_message_nowait': "(self, message_id: 'int') -> 'None'",
    'require': "(self, result: 'CommandAck', what: 'str') -> 'CommandAck'",
    'return_to_launch': "(self) -> 'CommandAck'",
    'send_heartbeat': "(self) -> 'None'",
    'set_arm_angles': "(self, angles_deg: 'Sequence[float | None]', *, on_progress: 'Callable[[int], None] | None' = None) -> 'CommandAck'",
    'set_formation': "(self, formation: 'str | int', *, time_limit_s: 'float' = 0.0, formation_names: 'Sequence[str] | None' = None, on_progress: 'Callable[[int], None] | None' = None) -> 'CommandAck'",
    'set_message_interval': "(self, message_id: 'int', rate_hz: 'float') -> 'CommandAck'",
    'set_mode': "(self, main_mode: 'int', sub_mode: 'int' = 0) -> 'CommandAck'",
    'start_mission': "(self) -> 'CommandAck'",
    'takeoff': "(self, altitude_m: 'float') -> 'CommandAck'",
    'upload_mission': "(self, items: 'Sequence[RawMissionItem]', *, mission_type: 'int' = 0, on_item: 'Callable[[int, int], None] | None' = None) -> 'int'",
    'wait_armed': "(self, armed: 'bool', timeout_s: 'float' = 3.0) -> 'bool'",
    'wait_for': "(self, predicate: 'Callable[[Any], bool]', timeout_s: 'float') -> 'Any | None'",
    'wait_heartbeat': "(self, timeout_s: 'float | None' = None) -> 'Any'",
    'wait_landed': "(self, timeout_s: 'float') -> 'bool'",
    'wait_mode': "(self, main_mode: 'int', sub_mode: 'int', timeout_s: 'float' = 3.0) -> 'bool'",
    'wait_position': "(self, north_m: 'float', east_m: 'float', down_m: 'float', *, radius_m: 'float', timeout_s: 'float', speed_below_m_s: 'float' = 0.1) -> 'bool'",
    'wait_vehicle_time': "(self, duration_s: 'float', *, timeout_s: 'float') -> 'bool'",
}
FUNCTION_SIGNATURES = {
    'connect': "(url: 'str' = 'udpin:127.0.0.1:14550', *, timeout_s: 'float | None' = None, **options: 'Any') -> 'VehicleLink'",
    'fly_mission': "(link: 'VehicleLink', items: 'Sequence[RawMissionItem]', *, timeout_s: 'float', force_arm: 'bool' = False, log: 'Callable[[str], None]' = <built-in function print>, stop: 'Callable[[], bool] | None' = None) -> 'MissionFlight'",
    'airframe_formations': "(airframe: 'str | Path' = 'foldquad') -> 'dict[str, tuple[float, float, float, float]]'",
}
#: plugin attribute of the link → the plugin's class
PLUGINS = {"action": Action, "waits": TelemetryWaits, "mission_transfer": MissionTransfer,
           "mission_follower": MissionFollower, "params": Params}


def test_every_vehicle_link_method_keeps_its_signature():
    public = {n for n in dir(client.VehicleLink) if not n.startswith("_")} | {"__init__", "__enter__", "__exit__"}
    assert public == set(VEHICLE_LINK_SIGNATURES)
    for name, sig in VEHICLE_LINK_SIGNATURES.items():
        assert str(inspect.signature(getattr(client.VehicleLink, name))) == sig, name
    for name, sig in FUNCTION_SIGNATURES.items():
        assert str(inspect.signature(getattr(client, name))) == sig, name


class _Recorder:
    """Stands in for a plugin: records each call and answers a token."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, tuple, dict]] = []

    def __getattr__(self, name: str):
        def call(*args, **kwargs):
            self.calls.append((name, args, kwargs))
            return ("answer", name)
        return call


@pytest.fixture()
def link():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    lk = client.VehicleLink(f"udpin:127.0.0.1:{port}", log=lambda line: None)
    yield lk
    lk.close()


def _forwarders() -> list[tuple[str, str]]:
    """(method, plugin attribute) for every VehicleLink method a plugin implements."""
    return [(name, attr) for attr, cls in PLUGINS.items() for name in VEHICLE_LINK_SIGNATURES
            if not name.startswith("_") and name in vars(cls)]


def test_every_plugin_method_is_reachable_from_the_link():
    # every public method of a plugin is one the link forwards (none is only on the plugin)
    forwarded = {name for name, _ in _forwarders()}
    for cls in PLUGINS.values():
        own = {n for n in vars(cls) if not n.startswith("_")}
        assert own <= forwarded, (cls.__name__, own - forwarded)
    assert len(forwarded) == 21


@pytest.mark.parametrize("name, attr", _forwarders())
def test_a_forwarding_method_hands_its_arguments_through(link, name, attr):
    # GIVEN the plugin replaced by a recorder WHEN the link's method is called with a distinct
    # token per parameter THEN the plugin method of that name got exactly those arguments (as
    # bound by its own signature) and its answer is returned
    rec = _Recorder()
    setattr(link, attr, rec)
    sig = inspect.signature(getattr(client.VehicleLink, name))
    args, kwargs = [], {}
    for p in list(sig.parameters.values())[1:]:
        token = ("token", p.name)
        if p.kind is p.KEYWORD_ONLY:
            kwargs[p.name] = token
        else:
            args.append(token)
    assert getattr(link, name)(*args, **kwargs) == ("answer", name)
    assert len(rec.calls) == 1 and rec.calls[0][0] == name
    plugin_sig = inspect.signature(getattr(PLUGINS[attr], name))
    got = plugin_sig.bind(None, *rec.calls[0][1], **rec.calls[0][2]).arguments
    got.pop("self")
    assert got == {p: ("token", p) for p in list(sig.parameters)[1:]}
    assert getattr(client.VehicleLink, name).__doc__ == getattr(PLUGINS[attr], name).__doc__
