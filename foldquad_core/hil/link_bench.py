"""The HIL link's own cost: ``python -m foldquad_core.hil.link_bench [ticks] [spin_s]``.

Per-message framing and codec costs and lockstep round trips over loopback TCP, with no
physics or control (what the link adds to each tick). Apart from :mod:`~foldquad_core.hil.stream`
because it uses the codec, which imports the stream's wire layouts: in the stream module it
made the two import each other (tests/test_architecture.py).
"""

from __future__ import annotations

import os
import time
from typing import Any

from foldquad_core.hil.stream import LinkClosedError, MavlinkFramer, MavlinkStream, accept, connect_with_retry, listen
from foldquad_core.mavlink2 import mavlink2


def benchmark(ticks: int = 3000, spin_s: float = 0.0) -> dict[str, float]:
    """Measure per-message costs and lockstep round trips over loopback TCP.

    A tick is what the SITL sends at 100 Hz (ODOMETRY, ACTUATOR_OUTPUT_STATUS,
    HIL_STATE_QUATERNION, HIL_SENSOR in one ``send``; HEARTBEAT every 100th) and the
    controller's HIL_ACTUATOR_CONTROLS reply, with the codec work of both ends; the
    controller end runs in a forked process, as in ``foldquad run``. No physics or
    control: this is the cost the link adds to each tick. ``spin_s`` is passed to both
    ends' :class:`MavlinkStream`.

    Returns
    -------
    dict
        ``*_us`` per-message or per-tick costs, µs, and ``lockstep_ticks_per_s``.
    """
    import numpy as np

    from foldquad_core.geo import HomePosition
    from foldquad_core.hil import codec as hc
    from foldquad_core.messages import ActuatorCommand, ActuatorStatus, ImuSample, StateEstimate

    scaling = hc.HilLinkScaling((0.5, 0.5, 0.25), 24.0)
    home = HomePosition(47.397742, 8.545594, 488.0)
    noise = hc.EstimateNoiseStd((0.01,) * 3, (0.001,) * 3, (0.01,) * 3, (0.001,) * 3)
    imu = ImuSample(0, np.array([0.0, 0.0, -9.8]), np.array([0.01, 0.02, 0.03]), 1013.25, 2.0)
    est = StateEstimate(0, np.array([0.1, 0.2, -2.0]), np.array([0.1, 0.0, 0.0]),
                        np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3))
    status = ActuatorStatus(0, np.full(4, 2.45), np.full(4, 0.785))
    truth = hc.GroundTruth(0, est.position_ned_m, est.velocity_ned_m_s, est.quaternion_wxyz,
                           est.angular_velocity_frd_rad_s, np.array([0.0, 0.0, -9.8]))
    cmd = ActuatorCommand(0, np.array([0.01, 0.0, 0.0]), 9.8, np.full(4, 0.785))

    def tick_messages(time_us: int) -> list[Any]:
        return [hc.encode_odometry(est, noise_std=noise), hc.encode_actuator_status(status),
                hc.encode_ground_truth(truth, home),
                hc.encode_hil_sensor(ImuSample(time_us, imu.accel_frd_m_s2, imu.gyro_frd_rad_s,
                                               imu.abs_pressure_hpa, imu.pressure_alt_m))]

    result: dict[str, float] = {}
    n = max(200, ticks // 2)
    msgs = tick_messages(0) + [hc.encode_heartbeat(), hc.encode_actuator_controls(cmd, scaling)]
    framer = MavlinkFramer()
    t0 = time.perf_counter()
    for _ in range(n):
        data = framer.encode_many(msgs)
    result["framer_encode_us_per_msg"] = (time.perf_counter() - t0) / (n * len(msgs)) * 1e6
    mav = mavlink2.MAVLink(None, 1, 1)
    t0 = time.perf_counter()
    for _ in range(n):
        b"".join([m.pack(mav) for m in msgs])
    result["pymavlink_pack_us_per_msg"] = (time.perf_counter() - t0) / (n * len(msgs)) * 1e6
    rx = MavlinkFramer()
    t0 = time.perf_counter()
    for _ in range(n):
        rx.feed(data)
    result["framer_parse_us_per_msg"] = (time.perf_counter() - t0) / (n * len(msgs)) * 1e6
    ref = mavlink2.MAVLink(None)
    t0 = time.perf_counter()
    for _ in range(n):
        ref.parse_buffer(data)
    result["pymavlink_parse_buffer_us_per_msg"] = (time.perf_counter() - t0) / (n * len(msgs)) * 1e6
    t0 = time.perf_counter()
    for k in range(n):
        tick_messages(k)
    result["codec_encode_us_per_tick"] = (time.perf_counter() - t0) / n * 1e6
    decoded = rx.feed(framer.encode_many(tick_messages(0)))
    t0 = time.perf_counter()
    for _ in range(n):
        hc.decode_odometry(decoded[0])
        hc.decode_actuator_status(decoded[1])
        hc.decode_ground_truth(decoded[2], home)
        hc.decode_hil_sensor(decoded[3])
    result["codec_decode_us_per_tick"] = (time.perf_counter() - t0) / n * 1e6

    server = listen("127.0.0.1", 0)
    port = server.getsockname()[1]
    pid = os.fork()
    if pid == 0:  # the controller end
        code = 0
        try:
            server.close()
            fc = MavlinkStream(connect_with_retry("127.0.0.1", port, 5.0), spin_s=spin_s,
                               expected_msg_ids={0, 107, 115, 331, 375})
            while True:
                for m in fc.recv_messages(5.0):
                    kind = type(m).id
                    if kind == mavlink2.MAVLINK_MSG_ID_HIL_SENSOR:
                        t_us = hc.decode_hil_sensor(m).time_us
                        fc.send(hc.encode_actuator_controls(
                            ActuatorCommand(t_us, cmd.torque_nm, cmd.thrust_n, cmd.arm_angle_targets_rad),
                            scaling))
                    elif kind == mavlink2.MAVLINK_MSG_ID_ODOMETRY:
                        hc.decode_odometry(m)
                    elif kind == mavlink2.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS:
                        hc.decode_actuator_status(m)
                    elif kind == mavlink2.MAVLINK_MSG_ID_HIL_STATE_QUATERNION:
                        hc.decode_ground_truth(m, home)
        except LinkClosedError:
            pass
        except BaseException:  # noqa: BLE001 (a forked child must never return into the caller)
            code = 1
        os._exit(code)
    try:
        sitl = MavlinkStream(accept(server, 10.0), src_component=25, spin_s=spin_s,
                             expected_msg_ids={mavlink2.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS})
        server.close()
        previous = hc.initial_command(cmd.arm_angle_targets_rad)
        t0 = time.perf_counter()
        for k in range(ticks):
            t_us = k * 10_000
            out = tick_messages(t_us)
            if k % 100 == 0:
                out.insert(0, hc.encode_heartbeat())
            sitl.send(*out)
            while True:
                replies = sitl.recv_messages(5.0)
                if not replies:
                    raise TimeoutError("benchmark: no reply within 5 s")
                previous = hc.decode_actuator_controls(replies[-1], scaling, previous).command
                if previous.time_us == t_us:
                    break
        elapsed = time.perf_counter() - t0
        sitl.close()
    finally:
        os.waitpid(pid, 0)
    result["lockstep_ticks_per_s"] = ticks / elapsed
    result["lockstep_us_per_tick"] = elapsed / ticks * 1e6
    return result


if __name__ == "__main__":
    import sys

    n_ticks = int(sys.argv[1]) if len(sys.argv) > 1 else 3000
    spin = float(sys.argv[2]) if len(sys.argv) > 2 else 0.0
    print(f"MAVLink HIL link benchmark: {n_ticks} lockstep ticks, spin_s = {spin}")
    for key, value in benchmark(n_ticks, spin).items():
        print(f"{key:36s} {value:10.2f}")
