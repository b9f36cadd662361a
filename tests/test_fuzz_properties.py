"""Property-based tests (hypothesis) of the decoders and the ground-station handlers.

Any bytes, any field values: no exception escapes, nothing non-finite reaches a setpoint
or the motors. The examples are bounded (``max_examples``) so the file runs in a few
seconds; ``HYPOTHESIS_PROFILE=long`` is not needed to find the classes of input covered
here (they are drawn per field type, with NaN, ±inf and the integer limits weighted in).
"""

from __future__ import annotations

import math
import socket

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from foldquad_core.hil import codec as hc
from foldquad_core.hil.link_config import load_link_config
from foldquad_core.mavlink2 import mavlink2 as m2
from test_gcs_link import Harness

# one xdist worker for the whole module: its module fixtures are built once (make test: --dist loadgroup)
pytestmark = pytest.mark.xdist_group("fuzz_properties")

#: Messages the vehicle's ground-station link handles (the ones a hostile sender would aim at).
HANDLED = ("HEARTBEAT", "COMMAND_LONG", "COMMAND_INT", "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM",
           "MISSION_REQUEST_LIST", "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK", "MISSION_CLEAR_ALL",
           "MISSION_SET_CURRENT", "PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET",
           "SET_POSITION_TARGET_LOCAL_NED", "SETUP_SIGNING", "RADIO_STATUS")
MSG_CLASSES = {cls.msgname: cls for cls in m2.mavlink_map.values()}
INT_RANGES = {"int8_t": (-2**7, 2**7 - 1), "uint8_t": (0, 2**8 - 1), "int16_t": (-2**15, 2**15 - 1),
              "uint16_t": (0, 2**16 - 1), "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1),
              "int64_t": (-2**63, 2**63 - 1), "uint64_t": (0, 2**64 - 1), "uint8_t_mavlink_version": (0, 255)}
# Commands worth weighting in (the ones the vehicle implements), besides any uint16.
KNOWN_COMMANDS = (400, 22, 21, 20, 176, 300, 224, 192, 178, 511, 512, 520, 31010, 187)


def _number(ftype: str):
    if ftype in ("float", "double"):
        width = 32 if ftype == "float" else 64
        return st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=width),
                         st.sampled_from([math.nan, math.inf, -math.inf, 0.0, 1.0, -1.0, 1e30, -1e30]))
    lo, hi = INT_RANGES[ftype]
    return st.one_of(st.integers(lo, hi), st.sampled_from([lo, hi, 0, 1]))


def _field(ftype: str, length: int, name: str):
    if ftype == "char" and name != "param_id":
        return st.binary(max_size=length)
    if name == "command":
        return st.one_of(st.sampled_from(KNOWN_COMMANDS), _number(ftype))
    if name == "param_id":      # real names too, so PARAM_SET / PARAM_REQUEST_READ reach the registry
        return st.one_of(st.sampled_from([b"MPC_ATT_Q_ROLL", b"MPC_POS_TILT", b"MPC_XY_CRUISE", b"COM_DL_LOSS_T",
                                          b"MIS_TAKEOFF_ALT", b"MAV_SR_ATT"]), st.binary(max_size=length))
    if name in ("target_system", "target_component"):
        return st.sampled_from([0, 1, 1, 1, 2, 255])          # mostly for us: reach the handlers
    if length:
        return st.lists(_number(ftype), min_size=length, max_size=length)
    return _number(ftype)


def _fields(cls):
    """(name, type, array length) in constructor order (pymavlink keeps array_lengths in wire order)."""
    return [(f, t, cls.array_lengths[cls.ordered_fieldnames.index(f)]) for f, t in zip(cls.fieldnames, cls.fieldtypes)]


def _values(cls):
    return st.tuples(*[_field(t, n, f) for f, t, n in _fields(cls)])


@st.composite
def hostile_message(draw):
    cls = MSG_CLASSES[draw(st.sampled_from(HANDLED))]
    return cls(*draw(_values(cls)))


@pytest.fixture(scope="module")
def harness():
    hh = Harness()
    yield hh
    hh.close()


def _client(hh) -> tuple[socket.socket, object]:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    mav = m2.MAVLink(None, srcSystem=255, srcComponent=190)
    return s, mav


def _assert_finite_outputs(hh) -> None:
    tel = hh.ctrl.last
    assert tel is not None
    assert math.isfinite(tel.thrust_cmd_n) and np.all(np.isfinite(tel.torque_cmd_nm)), tel
    assert np.all(np.isfinite(tel.reference_position_ned_m)) and np.all(np.isfinite(tel.reference_velocity_ned_m_s))
    assert np.all(np.isfinite(hh.ctrl.servo_targets_rad))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.binary(max_size=400))
def test_any_bytes_never_escape_the_receive_path(harness, data):
    ep = harness.link.endpoints[0]
    harness.link._receive(ep, data, ("127.0.0.1", 40001), 0.0)
    harness.link._receive(ep, b"\xfd" + data, ("127.0.0.1", 40002), 0.0)   # looks like a frame start
    assert harness.link.handler_errors == {}


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                  HealthCheck.too_slow])
@given(msg=hostile_message())
def test_any_field_values_are_handled_without_exception_or_nan(harness, msg):
    sock, mav = _client(harness)
    try:
        buf = bytes(msg.pack(mav))
    finally:
        sock.close()
    ep = harness.link.endpoints[1]
    harness.link._receive(ep, buf, ("127.0.0.1", 40003), harness.link._clock())
    # every handler ran inside the catch-all; none of them may have needed it
    assert harness.link.handler_errors == {}, harness.link.handler_errors
    harness.tick()          # the controller flies on whatever the commands set up
    _assert_finite_outputs(harness)


@settings(max_examples=300, deadline=None)
@given(msg=st.sampled_from(["ODOMETRY", "HIL_SENSOR", "ACTUATOR_OUTPUT_STATUS", "HIL_ACTUATOR_CONTROLS"])
       .flatmap(lambda name: st.tuples(st.just(name), _values(MSG_CLASSES[name]))))
def test_hil_decoders_return_finite_values_or_a_decode_error(msg):
    name, values = msg
    m = MSG_CLASSES[name](*values)
    if name == "HIL_ACTUATOR_CONTROLS":
        scaling = load_link_config()[0].scaling
        out = hc.decode_actuator_controls(m, scaling, hc.initial_command([0.0] * 4))
        cmd = out.command
        assert math.isfinite(cmd.thrust_n) and np.all(np.isfinite(cmd.torque_nm))
        assert np.all(np.isfinite(cmd.arm_angle_targets_rad))
        return
    decode = {"ODOMETRY": hc.decode_odometry, "HIL_SENSOR": hc.decode_hil_sensor,
              "ACTUATOR_OUTPUT_STATUS": hc.decode_actuator_status}[name]
    try:
        out = decode(m)
    except hc.HilDecodeError:
        return
    if name == "HIL_SENSOR":
        # a sensor group not flagged in fields_updated is absent (NaN by contract); the flagged ones are finite
        groups = {hc.FIELDS_ACCEL: out.accel_frd_m_s2, hc.FIELDS_GYRO: out.gyro_frd_rad_s,
                  hc.FIELDS_BARO: (out.abs_pressure_hpa, out.pressure_alt_m, out.temperature_c)}
        for bits, v in groups.items():
            if out.fields_updated & bits == bits:
                assert np.all(np.isfinite(np.asarray(v, dtype=float))), (name, out)
        return
    for f in out.__dataclass_fields__:
        v = getattr(out, f)
        if isinstance(v, (float, int)) and not isinstance(v, bool):
            assert math.isfinite(v), (name, out)
        elif isinstance(v, (tuple, list, np.ndarray)):
            assert np.all(np.isfinite(np.asarray(v, dtype=float))), (name, out)
