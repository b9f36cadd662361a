"""Parameters for :class:`~foldquad.gcs.client.VehicleLink` (MAVSDK's Param plugin): read one, set one
with the parameter's own type (checked against the echo), list all with missing indices
re-requested. Integer parameters travel bytewise when the vehicle says it does so
(AUTOPILOT_VERSION capabilities, as PX4), C-cast otherwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from foldquad.gcs.protocol import (
    _PARAM_INT_TYPES,
    EXIT_NO_ANSWER,
    EXIT_REJECTED,
    EXIT_USAGE,
    MSG_ID_AUTOPILOT_VERSION,
    PARAM_TYPE_NAMES,
    GcsError,
    _f32,
    decode_param_value,
    encode_param_value,
)
from foldquad.gcs.transport import Transport
from foldquad_core.mavlink2 import mavlink2


@dataclass(frozen=True)
class ParamValue:
    """A parameter as the vehicle reported it."""

    name: str
    value: float | int
    param_type: int
    index: int
    count: int

    def __str__(self) -> str:
        v = f"{self.value:g}" if isinstance(self.value, float) else str(self.value)
        return f"{self.name} = {v} ({PARAM_TYPE_NAMES.get(self.param_type, self.param_type)})"


class Params:
    """Parameter read, write and list on a :class:`Transport`."""

    def __init__(self, link: Transport) -> None:
        self._link = link

    def _param_bytewise(self) -> bool:
        if self._link.telemetry.capabilities is None:
            self._link.request_message(MSG_ID_AUTOPILOT_VERSION, "AUTOPILOT_VERSION")
        caps = self._link.telemetry.capabilities or 0
        return bool(caps & mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)

    def _param_from_msg(self, m: Any, bytewise: bool) -> ParamValue:
        return ParamValue(str(m.param_id), decode_param_value(m.param_value, m.param_type, bytewise=bytewise),
                          int(m.param_type), int(m.param_index), int(m.param_count))

    @staticmethod
    def _param_id(name: str) -> bytes:
        b = name.encode("ascii", "strict")
        if not 1 <= len(b) <= 16:
            raise GcsError(f"parameter name {name!r}: 1 to 16 ASCII characters", EXIT_USAGE)
        return b

    def param_get(self, name: str) -> ParamValue:
        """PARAM_REQUEST_READ by name; returns the PARAM_VALUE answer.

        Raises
        ------
        GcsError
            :data:`EXIT_REJECTED` if the vehicle never answers for that name (PX4 stays
            silent for unknown names), after all retries.
        """
        pid = self._param_id(name)
        bytewise = self._param_bytewise()
        for _ in range(self._link.timing.param_retries + 1):
            self._link.mav.send(self._link.mav.param_request_read_encode(self._link.target_system, self._link.target_component, pid, -1))
            m = self._link.wait_for(lambda m: m.get_type() == "PARAM_VALUE" and str(m.param_id) == name,
                              self._link.timing.param_timeout_s)
            if m is not None:
                return self._param_from_msg(m, bytewise)
        raise GcsError(f"parameter {name}: no PARAM_VALUE after {self._link.timing.param_retries + 1} requests "
                       f"(unknown to the vehicle?)", EXIT_REJECTED)

    def param_set(self, name: str, value: float) -> tuple[ParamValue, ParamValue]:
        """PARAM_SET with the parameter's own type; returns (before, after) as echoed.

        Raises
        ------
        GcsError
            :data:`EXIT_REJECTED` when the echoed value differs from the one sent (the
            vehicle refused it and echoed the old value), or the name is unknown;
            :data:`EXIT_NO_ANSWER` without an echo.
        """
        before = self.param_get(name)
        bytewise = self._param_bytewise()
        if before.param_type in _PARAM_INT_TYPES:
            if float(value) != math.floor(float(value)):
                raise GcsError(f"parameter {name} is {PARAM_TYPE_NAMES[before.param_type]}: {value!r} is "
                               f"not an integer", EXIT_USAGE)
            want: float | int = int(value)
        else:
            want = _f32(value)
        raw = encode_param_value(want, before.param_type, bytewise=bytewise)
        for _ in range(self._link.timing.param_retries + 1):
            self._link.mav.send(self._link.mav.param_set_encode(self._link.target_system, self._link.target_component,
                                                    self._param_id(name), raw, before.param_type))
            m = self._link.wait_for(lambda m: m.get_type() == "PARAM_VALUE" and str(m.param_id) == name,
                              self._link.timing.param_timeout_s)
            if m is None:
                continue
            after = self._param_from_msg(m, bytewise)
            same = after.value == want or (isinstance(want, float) and math.isnan(want)
                                           and isinstance(after.value, float) and math.isnan(after.value))
            if not same:
                raise GcsError(f"parameter {name}: the vehicle refused {value!r} and kept {after.value!r}",
                               EXIT_REJECTED)
            return before, after
        raise GcsError(f"parameter {name}: no PARAM_VALUE echo after PARAM_SET", EXIT_NO_ANSWER)

    def param_list(self) -> list[ParamValue]:
        """PARAM_REQUEST_LIST; missing indices are re-requested one by one.

        Raises
        ------
        GcsError
            :data:`EXIT_NO_ANSWER` if nothing comes, or some indices never arrive.
        """
        bytewise = self._param_bytewise()
        got: dict[int, ParamValue] = {}
        count: int | None = None
        self._link.mav.send(self._link.mav.param_request_list_encode(self._link.target_system, self._link.target_component))
        rounds = 0
        while True:
            m = self._link.wait_for(lambda m: m.get_type() == "PARAM_VALUE", self._link.timing.param_timeout_s)
            if m is not None:
                p = self._param_from_msg(m, bytewise)
                count = p.count
                if 0 <= p.index < count:
                    got[p.index] = p
                if len(got) == count:
                    break
                continue
            rounds += 1
            if count is None:
                if rounds > self._link.timing.param_retries:
                    raise GcsError("parameter list: no PARAM_VALUE from the vehicle", EXIT_NO_ANSWER)
                self._link.mav.send(self._link.mav.param_request_list_encode(self._link.target_system, self._link.target_component))
                continue
            missing = [i for i in range(count) if i not in got]
            if rounds > self._link.timing.param_retries:
                raise GcsError(f"parameter list: {len(missing)} of {count} parameters never arrived "
                               f"(indices {missing[:10]})", EXIT_NO_ANSWER)
            for i in missing:
                self._link.mav.send(self._link.mav.param_request_read_encode(self._link.target_system, self._link.target_component,
                                                                 b"", i))
        return [got[i] for i in sorted(got)]


__all__ = ["ParamValue", "Params"]
