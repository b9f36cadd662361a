"""Waiting on the vehicle's telemetry for :class:`~foldquad.gcs.client.VehicleLink` (what a script
polls MAVSDK's Telemetry plugin for): landed, at a position, some vehicle time passed, and the
actuator outputs recorded over a window of vehicle time. Every wait is bounded in wall time.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

from foldquad.gcs.protocol import MAV_LANDED_STATE_ON_GROUND
from foldquad.gcs.transport import Transport
from foldquad_core.mavlink2 import mavlink2


@dataclass(frozen=True)
class ActuatorSample:
    """One ACTUATOR_OUTPUT_STATUS as the vehicle sent it (:meth:`TelemetryWaits.record_actuators`).

    Attributes
    ----------
    vehicle_time_s : float
        The message's ``time_usec``: the vehicle's (here: simulation) time, s.
    motor_thrusts_n : tuple of 4 float
        Motor thrusts 1..4 (paper numbering), N (``actuator[0:4]``).
    arm_angles_rad : tuple of 4 float
        Measured arm angles 1..4, rad (``actuator[4:8]``).
    """

    vehicle_time_s: float
    motor_thrusts_n: tuple[float, float, float, float]
    arm_angles_rad: tuple[float, float, float, float]


class TelemetryWaits:
    """Waits on the :class:`Telemetry` picture of a :class:`Transport`."""

    def __init__(self, link: Transport) -> None:
        self._link = link

    def wait_landed(self, timeout_s: float) -> bool:
        """Wait (wall clock) until EXTENDED_SYS_STATE says ON_GROUND; True if it did.

        The landed state is requested every 0.3 s (its stream is paced on wall time, slow
        next to a vehicle running faster than real time).
        """
        end = time.monotonic() + timeout_s
        while True:
            if self._link.telemetry.landed_state == MAV_LANDED_STATE_ON_GROUND:
                return True
            if time.monotonic() >= end:
                return False
            self._link.request_message_nowait(mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE)
            self._link.request_message_nowait(mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
            self._link.wait_for(lambda m: m.get_type() == "EXTENDED_SYS_STATE"
                          and int(m.landed_state) == MAV_LANDED_STATE_ON_GROUND,
                          min(0.3, max(0.0, end - time.monotonic())))

    def wait_position(self, north_m: float, east_m: float, down_m: float, *, radius_m: float,
                      timeout_s: float, speed_below_m_s: float = 0.1) -> bool:
        """Wait (wall clock) until LOCAL_POSITION_NED is within ``radius_m`` of the point and
        slower than ``speed_below_m_s``; True if it was.

        Positions are NED about home, m (down = −altitude).
        """
        target = (float(north_m), float(east_m), float(down_m))

        def there() -> bool:
            tel = self._link.telemetry
            if tel.position_ned_m is None or tel.velocity_ned_m_s is None:
                return False
            return (math.dist(tel.position_ned_m, target) <= radius_m
                    and math.hypot(*tel.velocity_ned_m_s) < speed_below_m_s)

        end = time.monotonic() + timeout_s
        while not there():
            if time.monotonic() >= end:
                return False
            self._link.wait_for(lambda m: m.get_type() == "LOCAL_POSITION_NED", end - time.monotonic())
        return True

    def wait_vehicle_time(self, duration_s: float, *, timeout_s: float) -> bool:
        """Let ``duration_s`` of the vehicle's own time pass (its message time stamps; on
        this vehicle simulation time, which runs faster than the wall clock at
        ``--speed max``); gives up after ``timeout_s`` of wall time. True if it passed."""
        end = time.monotonic() + timeout_s
        while self._link.telemetry.vehicle_time_s is None:
            if time.monotonic() >= end:
                return False
            self._link.recv(end - time.monotonic())
        until = self._link.telemetry.vehicle_time_s + float(duration_s)
        while self._link.telemetry.vehicle_time_s < until:
            if time.monotonic() >= end:
                return False
            self._link.recv(end - time.monotonic())
        return True

    def record_actuators(self, duration_s: float, *, timeout_s: float) -> list[ActuatorSample]:
        """Every ACTUATOR_OUTPUT_STATUS over the next ``duration_s`` of vehicle time.

        The window starts at the first sample received and is measured on the samples'
        own ``time_usec``; the stream's rate is the vehicle's (raise it with
        :meth:`set_message_interval` for more samples). Stops after ``timeout_s`` of wall
        time with what it has.
        """
        samples: list[ActuatorSample] = []
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            m = self._link.wait_for(lambda m: m.get_type() == "ACTUATOR_OUTPUT_STATUS", end - time.monotonic())
            if m is None:
                break
            a = [float(v) for v in m.actuator]
            s = ActuatorSample(m.time_usec * 1e-6, (a[0], a[1], a[2], a[3]), (a[4], a[5], a[6], a[7]))
            if samples and s.vehicle_time_s - samples[0].vehicle_time_s > duration_s:
                break
            samples.append(s)
        return samples


__all__ = ["ActuatorSample", "TelemetryWaits"]
