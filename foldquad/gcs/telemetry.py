"""The ground station's picture of the vehicle, updated from every received message.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from foldquad.gcs.protocol import LANDED_STATES, MISSION_STATES, formation_from_angles, px4_mode_name
from foldquad_core.mavlink2 import mavlink2


# ======================================================================================
# Telemetry picture
# ======================================================================================
@dataclass
class Telemetry:
    """The latest vehicle state seen on the link (updated by :meth:`observe`).

    Positions NED in m (``LOCAL_POSITION_NED``), thrusts in N and arm angles in rad
    (``ACTUATOR_OUTPUT_STATUS`` actuator[0..3] and [4..7], the layout of the HIL link).
    """

    heartbeats: int = 0
    custom_mode: int | None = None
    base_mode: int = 0
    system_status: int | None = None
    position_ned_m: tuple[float, float, float] | None = None
    velocity_ned_m_s: tuple[float, float, float] | None = None
    #: Roll, pitch, yaw (rad) of the newest ATTITUDE.
    attitude_rad: tuple[float, float, float] | None = None
    relative_alt_m: float | None = None
    motor_thrusts_n: tuple[float, ...] | None = None
    arm_angles_rad: tuple[float, ...] | None = None
    mission_seq: int | None = None
    mission_total: int | None = None
    mission_state: int | None = None
    reached: list[int] = field(default_factory=list)
    landed_state: int | None = None
    home_amsl_m: float | None = None
    home_lat_lon_deg: tuple[float, float] | None = None
    capabilities: int | None = None
    #: SYS_STATUS's PREARM_CHECK: True when the vehicle's pre-arm checks pass (None: not reported yet).
    prearm_ok: bool | None = None
    sys_status_count: int = 0
    statustexts: list[tuple[int, str]] = field(default_factory=list)
    #: Chunks of multi-part STATUSTEXTs (MAVLink 2 ``id`` != 0) still being received.
    _statustext_parts: dict[int, tuple[int, list[str]]] = field(default_factory=dict)
    #: Vehicle time of the newest time-stamped message (time_boot_ms / time_usec), s. On
    #: this vehicle it is the simulation time, so events can be placed in the run's log.
    vehicle_time_s: float | None = None
    #: Vehicle time at which each MISSION_ITEM_REACHED arrived (the newest stamp seen
    #: before it: a lower bound, late telemetry only makes it earlier), s.
    reached_vehicle_time_s: dict[int, float] = field(default_factory=dict)

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def mode(self) -> str:
        return "?" if self.custom_mode is None else px4_mode_name(self.custom_mode)

    def observe(self, msg: Any) -> tuple[int, str] | None:
        """Update from one received message (ignores the ones it does not track).

        Returns a completed STATUSTEXT as ``(severity, text)`` — a long text arrives as
        several 50-character chunks with the same ``id`` and is joined, ending with the
        first chunk shorter than 50 characters — else None.
        """
        t = msg.get_type()
        if t in ("ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"):
            self.vehicle_time_s = msg.time_boot_ms * 1e-3
        elif t == "ACTUATOR_OUTPUT_STATUS" and msg.time_usec:
            self.vehicle_time_s = msg.time_usec * 1e-6
        if t == "HEARTBEAT":
            self.heartbeats += 1
            self.custom_mode = int(msg.custom_mode)
            self.base_mode = int(msg.base_mode)
            self.system_status = int(msg.system_status)
        elif t == "ATTITUDE":
            self.attitude_rad = (float(msg.roll), float(msg.pitch), float(msg.yaw))
        elif t == "LOCAL_POSITION_NED":
            self.position_ned_m = (float(msg.x), float(msg.y), float(msg.z))
            self.velocity_ned_m_s = (float(msg.vx), float(msg.vy), float(msg.vz))
        elif t == "GLOBAL_POSITION_INT":
            self.relative_alt_m = msg.relative_alt / 1000.0
        elif t == "ACTUATOR_OUTPUT_STATUS":
            a = list(msg.actuator)
            self.motor_thrusts_n = tuple(float(v) for v in a[0:4])
            self.arm_angles_rad = tuple(float(v) for v in a[4:8])
        elif t == "MISSION_CURRENT":
            self.mission_seq = int(msg.seq)
            self.mission_total = int(getattr(msg, "total", 0) or 0)
            self.mission_state = int(getattr(msg, "mission_state", 0) or 0)
        elif t == "MISSION_ITEM_REACHED":
            self.reached.append(int(msg.seq))
            if self.vehicle_time_s is not None:
                self.reached_vehicle_time_s.setdefault(int(msg.seq), self.vehicle_time_s)
        elif t == "EXTENDED_SYS_STATE":
            self.landed_state = int(msg.landed_state)
        elif t == "HOME_POSITION":
            self.home_amsl_m = msg.altitude / 1000.0
            self.home_lat_lon_deg = (msg.latitude / 1e7, msg.longitude / 1e7)
        elif t == "AUTOPILOT_VERSION":
            self.capabilities = int(msg.capabilities)
        elif t == "SYS_STATUS":
            self.sys_status_count += 1
            bit = mavlink2.MAV_SYS_STATUS_PREARM_CHECK
            if int(msg.onboard_control_sensors_present) & bit:
                self.prearm_ok = bool(int(msg.onboard_control_sensors_health) & bit)
        elif t == "STATUSTEXT":
            return self._statustext(msg)
        return None

    def _statustext(self, msg: Any) -> tuple[int, str] | None:
        text = str(msg.text).rstrip("\x00")
        sid = int(getattr(msg, "id", 0) or 0)
        if sid == 0:
            done = (int(msg.severity), text)
        else:
            sev, parts = self._statustext_parts.get(sid, (int(msg.severity), []))
            parts.append(text)
            if len(text) >= 50:
                self._statustext_parts[sid] = (sev, parts)
                return None
            self._statustext_parts.pop(sid, None)
            done = (sev, "".join(parts))
        self.statustexts.append(done)
        return done

    def describe(self, formations: dict[str, Sequence[float]]) -> str:
        """One line: mode, armed, landed state, position, formation, arms, thrusts, mission item."""
        parts = [f"mode {self.mode}", "ARMED" if self.armed else "disarmed"]
        if self.landed_state is not None:
            parts.append(LANDED_STATES.get(self.landed_state, str(self.landed_state)).lower().replace("_", " "))
        if self.position_ned_m is not None:
            n, e, d = self.position_ned_m
            parts.append(f"NED ({n:+.2f}, {e:+.2f}, {d:+.2f}) m (alt {-d:.2f} m)")
        else:
            parts.append("NED ?")
        if self.arm_angles_rad is not None:
            form = formation_from_angles(self.arm_angles_rad, formations)
            parts.append(f"formation {form or 'moving/custom'}")
            parts.append("arms " + "/".join(f"{math.degrees(a):.0f}" for a in self.arm_angles_rad) + " deg")
        else:
            parts.append("formation ?")
        if self.motor_thrusts_n is not None:
            parts.append("motors " + "/".join(f"{v:.2f}" for v in self.motor_thrusts_n) + " N")
        if self.mission_seq is not None:
            total = self.mission_total
            tot = "-" if total in (None, 0xFFFF) else str(total)
            state = MISSION_STATES.get(self.mission_state or 0, "?").lower().replace("_", " ")
            parts.append(f"mission item {self.mission_seq}/{tot} ({state})")
        return ", ".join(parts)
