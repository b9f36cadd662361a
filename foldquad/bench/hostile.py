"""Bad and hostile MAVLink traffic for the fuzz test and the soak (seeded, reproducible).

* :func:`invalid_packets` — packets the vehicle must drop without effect: valid frames
  with the CRC broken, payload bytes flipped (checked to fail the CRC: a flip that happens
  to keep it valid is discarded), truncated frames, random garbage, frames with a wrong
  header (bad length, unknown incompat flags), and well-formed commands for *another*
  system (target 2..254), from a pool of real messages (heartbeats, dangerous commands,
  PARAM_SETs, mission clears).
* :func:`hostile_packets` — valid, CRC-correct packets for this vehicle with random
  content: COMMAND_LONG/INT of the implemented commands and random ids with NaN/±inf/
  extreme parameters, PARAM_SETs of real names with extreme values, PARAM_REQUEST_LISTs,
  OFFBOARD setpoints with non-finite or huge fields, mission messages with random fields.
* :func:`flood_packets` — the soak's load mix: PARAM_REQUEST_LIST, random COMMAND_LONGs and
  PARAM_SETs (their values drawn from the parameter's current range).
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np

from foldquad_core.constants import FORCE_ARM_MAGIC, MAV_CMD_FORMATION
from foldquad_core.mavlink2 import mavlink2 as m2

#: Commands the vehicle implements (arm, takeoff, land, RTL, set mode, mission start, set current,
#: reposition, change speed, set interval, request message, capabilities, formation, set actuator).
IMPLEMENTED_COMMANDS = (400, 22, 21, 20, 176, 300, 224, 192, 178, 511, 512, 520, MAV_CMD_FORMATION, 187)
#: Real parameter names (a PARAM_SET that reaches the registry).
PARAM_NAMES = (b"MPC_ATT_Q_ROLL", b"MPC_ATT_R_YAW", b"MPC_POS_Q_X", b"MPC_POS_TILT", b"MPC_XY_CRUISE",
               b"MIS_TAKEOFF_ALT", b"COM_DL_LOSS_T", b"MAV_SR_ATT", b"FRM_TRANS_T")
_EXTREMES = (math.nan, math.inf, -math.inf, 1e38, -1e38, 0.0, -1.0, 1.0, FORCE_ARM_MAGIC, 1e-45)


def _value(rng: np.random.Generator) -> float:
    if rng.random() < 0.5:
        return float(_EXTREMES[rng.integers(len(_EXTREMES))])
    return float(np.float32(rng.normal(0.0, 10.0 ** rng.integers(0, 8))))


def _encoder(sysid: int) -> m2.MAVLink:
    return m2.MAVLink(None, srcSystem=sysid, srcComponent=190)


def _pool(rng: np.random.Generator, mav: m2.MAVLink, target: int) -> list[bytes]:
    """Real, CRC-valid frames addressed to ``target`` (the material the mutations start from)."""
    msgs = [
        mav.heartbeat_encode(m2.MAV_TYPE_GCS, m2.MAV_AUTOPILOT_INVALID, 0, 0, 0),
        mav.command_long_encode(target, 1, 400, 0, 0, FORCE_ARM_MAGIC, 0, 0, 0, 0, 0),  # force disarm
        mav.command_long_encode(target, 1, 21, 0, 0, 0, 0, 0, 0, 0, 0),                 # land
        mav.command_long_encode(target, 1, 176, 0, 1, 4, 6, 0, 0, 0, 0),                # mode
        mav.command_int_encode(target, 1, 6, 192, 0, 0, -1, 0, 0, 0, 473977465, 85455939, 30.0),
        mav.param_set_encode(target, 1, b"MPC_ATT_Q_ROLL", 0.0, m2.MAV_PARAM_TYPE_REAL32),
        mav.mission_clear_all_encode(target, 1, 0),
        mav.mission_count_encode(target, 1, 3, 0),
        mav.set_position_target_local_ned_encode(0, target, 1, 1, 0b110111111000, 50, 50, -10, 0, 0, 0,
                                                 0, 0, 0, 0, 0),
        mav.param_request_list_encode(target, 1),
    ]
    return [bytes(m.pack(mav)) for m in msgs]


def _still_valid(frame: bytes) -> bool:
    p = m2.MAVLink(None)
    p.robust_parsing = True
    try:
        msgs = p.parse_buffer(frame) or []
    except Exception:  # noqa: BLE001 - pymavlink raises plain errors on some garbage
        return False
    return any(m.get_type() != "BAD_DATA" and not m.get_type().startswith("UNKNOWN") for m in msgs)


def invalid_packets(n: int, seed: int = 0, *, target: int = 1) -> list[bytes]:
    """``n`` packets that must not change anything on vehicle ``target`` (see the module docstring)."""
    rng = np.random.default_rng(seed)
    mav = _encoder(200)
    pool = _pool(rng, mav, target)
    other = [_pool(rng, _encoder(201), t) for t in (2, 7, 42, 254)]
    out: list[bytes] = []
    while len(out) < n:
        kind = rng.integers(6)
        base = bytearray(pool[rng.integers(len(pool))])
        if kind == 0:                               # CRC broken
            base[-1 - rng.integers(2)] ^= int(rng.integers(1, 256))
            out.append(bytes(base))
        elif kind == 1:                             # payload bytes flipped, CRC left as it was
            for _ in range(int(rng.integers(1, 4))):
                i = int(rng.integers(10, len(base) - 2))
                base[i] ^= int(rng.integers(1, 256))
            if not _still_valid(bytes(base)):
                out.append(bytes(base))
        elif kind == 2:                             # truncated
            out.append(bytes(base[:int(rng.integers(1, len(base)))]))
        elif kind == 3:                             # garbage (sometimes starting like a frame)
            g = rng.integers(0, 256, int(rng.integers(1, 280)), dtype=np.uint8).tobytes()
            out.append((b"\xfd" + g) if rng.random() < 0.5 else g)
        elif kind == 4:                             # bad header: length or incompat flags
            if rng.random() < 0.5:
                base[1] = (base[1] + int(rng.integers(1, 255))) % 256
            else:
                base[2] |= 0x02 << int(rng.integers(0, 6))
            if not _still_valid(bytes(base)):
                out.append(bytes(base))
        else:                                       # valid, but for another system
            p = other[rng.integers(len(other))]
            out.append(p[1 + rng.integers(len(p) - 1)])   # not the heartbeat (no target)
    return out


def hostile_packets(n: int, seed: int = 0, *, target: int = 1) -> list[bytes]:
    """``n`` valid packets for vehicle ``target`` with random, often non-finite or extreme content."""
    rng = np.random.default_rng(seed)
    out: list[bytes] = []
    encoders = [_encoder(int(s)) for s in rng.integers(2, 250, 8)]
    for _ in range(n):
        mav = encoders[rng.integers(len(encoders))]
        kind = rng.integers(7)
        if kind <= 1:
            cmd = int(IMPLEMENTED_COMMANDS[rng.integers(len(IMPLEMENTED_COMMANDS))] if rng.random() < 0.8
                      else rng.integers(0, 65536))
            msg = mav.command_long_encode(target, 1, cmd, int(rng.integers(0, 256)), *[_value(rng) for _ in range(7)])
        elif kind == 2:
            cmd = int(IMPLEMENTED_COMMANDS[rng.integers(len(IMPLEMENTED_COMMANDS))])
            msg = mav.command_int_encode(target, 1, int(rng.integers(0, 20)), cmd, 0, 0,
                                         *[_value(rng) for _ in range(4)], int(rng.integers(-2**31, 2**31)),
                                         int(rng.integers(-2**31, 2**31)), _value(rng))
        elif kind == 3:
            msg = mav.param_set_encode(target, 1, PARAM_NAMES[rng.integers(len(PARAM_NAMES))], _value(rng),
                                       int(rng.integers(0, 11)))
        elif kind == 4:
            msg = mav.set_position_target_local_ned_encode(
                0, target, 1, int(rng.integers(0, 22)), int(rng.integers(0, 65536)),
                *[_value(rng) for _ in range(11)])
        elif kind == 5:
            choice = rng.integers(4)
            if choice == 0:
                msg = mav.mission_count_encode(target, 1, int(rng.integers(0, 65536)), int(rng.integers(0, 256)))
            elif choice == 1:
                msg = mav.mission_item_int_encode(target, 1, int(rng.integers(0, 65536)), int(rng.integers(0, 20)),
                                                  int(rng.integers(0, 65536)), 0, 1, *[_value(rng) for _ in range(4)],
                                                  int(rng.integers(-2**31, 2**31)), int(rng.integers(-2**31, 2**31)),
                                                  _value(rng), 0)
            elif choice == 2:
                msg = mav.mission_request_int_encode(target, 1, int(rng.integers(0, 65536)), 0)
            else:
                msg = mav.mission_set_current_encode(target, 1, int(rng.integers(0, 65536)))
        else:
            msg = mav.param_request_list_encode(target, 1)
        out.append(bytes(msg.pack(mav)))
    return out


def flood_packets(rng: np.random.Generator, mav: m2.MAVLink, n: int, *, target: int = 1,
                  harmless_commands: bool = False, rebuild_param: tuple[bytes, float] | None = None
                  ) -> Iterator[bytes]:
    """The soak's flood: PARAM_REQUEST_LIST, random COMMAND_LONGs, PARAM_SETs (1/3 each).

    ``harmless_commands``: only commands that leave a hovering vehicle where it is (request
    message, set message interval of non-heartbeat streams, capabilities, unsupported ids) —
    for a flood that the vehicle *accepts* (a signed one) while it must keep hovering.
    ``rebuild_param`` (name, current value): the PARAM_SETs write that value back — a real QP
    rebuild each time, with the same weights, so the flight is unchanged.
    """
    for _ in range(n):
        k = rng.integers(3)
        if k == 0:
            msg = mav.param_request_list_encode(target, 1)
        elif k == 1:
            if harmless_commands:
                choice = rng.integers(4)
                if choice == 0:
                    msg = mav.command_long_encode(target, 1, 512, 0, float(rng.choice([148, 242, 33, 30])),
                                                  0, 0, 0, 0, 0, 0)
                elif choice == 1:
                    msg = mav.command_long_encode(target, 1, 520, 0, 1, 0, 0, 0, 0, 0, 0)
                elif choice == 2:
                    msg = mav.command_long_encode(target, 1, 511, 0, 30, float(rng.integers(20_000, 100_000)),
                                                  0, 0, 0, 0, 0)
                else:
                    msg = mav.command_long_encode(target, 1, int(rng.integers(40000, 50000)), 0,
                                                  *[_value(rng) for _ in range(7)])
            else:
                cmd = int(IMPLEMENTED_COMMANDS[rng.integers(len(IMPLEMENTED_COMMANDS))])
                msg = mav.command_long_encode(target, 1, cmd, 0, *[_value(rng) for _ in range(7)])
        else:
            if rebuild_param is not None:
                name, value = rebuild_param
            else:
                name, value = PARAM_NAMES[rng.integers(len(PARAM_NAMES))], _value(rng)
            msg = mav.param_set_encode(target, 1, name, value, m2.MAV_PARAM_TYPE_REAL32)
        yield bytes(msg.pack(mav))


__all__ = ["IMPLEMENTED_COMMANDS", "PARAM_NAMES", "flood_packets", "hostile_packets", "invalid_packets"]
