# Flight-computer target profiles: how the controller would run on a given board.
# Selected with --target NAME on foldquad-sitl, foldquad-fc and foldquad run; read by
# foldquad_core.targets.load_targets. Both processes read this file: the controller applies
# loop_rate_hz, the SITL (which owns simulated time) the compute-time delay and the two
# bus latencies. Every key is optional (defaults: 0, loop_rate_hz 100).
#
#   compute_time_scale   a command takes effect this many times the controller's measured
#                        compute time after its tick (0 = off: plain lockstep)
#   compute_jitter_ms    + a delay uniform in [0, this] ms (needs compute_time_scale > 0)
#   loop_rate_hz         attitude-loop rate; divides the HIL rate (configs/sitl.yaml). Below
#                        it the attitude MPC is built for the longer step (sample_time_s =
#                        1 / loop_rate_hz; horizons and per-step limits as tuned, so it looks
#                        further ahead and slews slower) and the ticks in between get the held
#                        command.
#   sensor_latency_ms ± sensor_jitter_ms        sensor bus -> controller (uniform)
#   actuator_latency_ms ± actuator_jitter_ms    controller -> actuators (uniform)
# A compute-time scale makes runs depend on this machine's timing; the latencies alone are
# drawn from seeded streams, so lockstep runs with them repeat exactly.
targets:
  ideal:
    description: the controller as in plain lockstep (no delay anywhere)
  desktop:
    description: this machine as it is, compute time and all
    compute_time_scale: 1.0
  companion:
    description: a companion computer (Raspberry Pi 4 class) on a UART to the ESCs
    compute_time_scale: 3.0
    compute_jitter_ms: 1.0
    sensor_latency_ms: 2.0
    sensor_jitter_ms: 1.0
    actuator_latency_ms: 2.0
    actuator_jitter_ms: 0.5
  slow_mcu:
    description: a slow flight computer running the loop at 50 Hz with 5 ms buses
    compute_time_scale: 8.0
    compute_jitter_ms: 2.0
    loop_rate_hz: 50
    sensor_latency_ms: 5.0
    sensor_jitter_ms: 2.0
    actuator_latency_ms: 5.0
    actuator_jitter_ms: 2.0
  laggy_bus:
    description: latencies only (deterministic in lockstep), 20 ms each way
    sensor_latency_ms: 20.0
    sensor_jitter_ms: 5.0
    actuator_latency_ms: 20.0
    actuator_jitter_ms: 5.0
