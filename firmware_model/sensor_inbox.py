"""The controller's side of the estimator's measurements: HIL messages in, one typed
:class:`~foldquad_core.messages.SensorFrame` per tick out.

The SITL sends, before each tick's HIL_SENSOR, the HIL_GPS fixes and the motion-capture
VISION_POSITION_ESTIMATEs due at that tick (each valid its latency earlier). The
controller process offers every such message here as it arrives (:meth:`SensorInbox.offer`)
and, on the HIL_SENSOR that runs the tick, takes the frame (:meth:`SensorInbox.take`):
this tick's IMU, barometer and magnetometer, the fixes and poses that arrived since the
last tick (oldest first) and the measured arm angles. An estimator reads
``FcProcess.sensor_frame`` or is called with it (``FcProcess.on_sensor_frame``).

A measurement the link cannot vouch for never reaches the frame: a message that does not
decode (:class:`~foldquad_core.hil.codec.HilDecodeError`: NaN, out of range, malformed),
a fix without a 3-D position (fix_type < 3), or a time of validity later than the tick
that delivers it is dropped and counted (``counters``), with the first few reasons kept.
"""

from __future__ import annotations

from foldquad_core.geo import HomePosition
from foldquad_core.hil import codec as hc
from foldquad_core.messages import GPS_FIX_3D, ActuatorStatus, ImuSample, SensorFrame

mav = hc.mavlink2
#: How many refusal reasons are kept (all are counted).
MAX_REASONS = 10


class SensorInbox:
    """Decodes and holds GPS fixes and motion-capture poses until the next tick.

    Parameters
    ----------
    home : HomePosition
        The NED origin (``sitl.home``) GPS positions are expressed about.
    """

    def __init__(self, home: HomePosition) -> None:
        self.home = home
        self._gps: list = []
        self._mocap: list = []
        self.counters = {"gps_fixes": 0, "gps_refused": 0, "gps_no_fix": 0, "mocap_poses": 0,
                         "mocap_refused": 0, "imu_absent": 0}
        #: the first MAX_REASONS refusals: "sensor: reason"
        self.refusals: list[str] = []

    def _refuse(self, counter: str, text: str) -> None:
        self.counters[counter] += 1
        if len(self.refusals) < MAX_REASONS:
            self.refusals.append(text)

    def offer(self, msg) -> None:
        """A HIL_GPS or VISION_POSITION_ESTIMATE as received (decoded when the tick takes it)."""
        mid = type(msg).id
        if mid == mav.MAVLINK_MSG_ID_VISION_POSITION_ESTIMATE:
            self._mocap.append(msg)
        elif mid == mav.MAVLINK_MSG_ID_HIL_GPS:
            self._gps.append(msg)

    def take(self, imu: ImuSample | None, actuators: ActuatorStatus | None, t_us: int) -> SensorFrame:
        """The frame of the tick at ``t_us`` (empties the inbox).

        The fixes and poses offered since the last tick are decoded here, stamped as
        received at ``t_us`` (one stamped after ``t_us`` is refused). ``imu`` is the tick's
        decoded HIL_SENSOR (None or a sample missing accelerometer or gyro gives
        ``frame.imu`` None, counted ``imu_absent``).
        """
        gps, mocap = [], []
        for msg in self._gps:
            try:
                fix = hc.decode_hil_gps(msg, self.home, received_us=t_us)
            except hc.HilDecodeError as exc:
                self._refuse("gps_refused", f"gps: {exc}")
                continue
            if fix.fix_type < GPS_FIX_3D:
                self.counters["gps_no_fix"] += 1
                continue
            gps.append(fix)
        for msg in self._mocap:
            try:
                mocap.append(hc.decode_vision_position(msg, received_us=t_us))
            except hc.HilDecodeError as exc:
                self._refuse("mocap_refused", f"mocap: {exc}")
        if self._gps:
            self._gps = []
        if self._mocap:
            self._mocap = []
        c = self.counters
        c["gps_fixes"] += len(gps)
        c["mocap_poses"] += len(mocap)
        ok = imu is not None and imu.has_imu
        if not ok:
            c["imu_absent"] += 1
        return SensorFrame(int(t_us), imu if ok else None, None if imu is None else imu.baro(),
                           None if imu is None else imu.mag(), tuple(gps), tuple(mocap),
                           None if actuators is None else actuators.arm_angles_rad)

    def summary(self) -> dict:
        """Counters and the first refusal reasons (for fc_summary.json)."""
        return {**self.counters, "refusals": list(self.refusals)}


__all__ = ["SensorInbox"]
