# HIL link and simulator settings, read by both foldquad-sitl and foldquad-fc
# (docs/mavlink.md). Times in s, rates in Hz, SI units throughout.
link:
  bind_address: 127.0.0.1        # SITL listens here on port 4560 + instance (loopback only)
  hil_rate_hz: 100               # HIL tick = attitude-MPC rate; divides physics_rate_hz
  connect_timeout_s: 30.0        # controller: keep retrying the connection this long
  accept_timeout_s: 60.0         # SITL: wait this long for the controller to connect
  # Busy-poll before sleeping in select (docs/mavlink.md section 5): avoids ~100 us
  # cross-CPU wake-ups per message in lockstep at the price of a busy core while waiting.
  spin_s: 0.002
  scaling:
    torque_max_nm: [0.1, 0.1, 0.1]   # = the attitude MPC's |u| <= 0.1 N m (configs/tuning/attitude_mpc.yaml)
    thrust_max_n: 24.0               # = 4 x motor_thrust_max_n of the airframe (checked at start-up)
    servo_range_deg: [0.0, 90.0]
sitl:
  physics_rate_hz: 1000
  ground_truth_rate_hz: 25       # HIL_STATE_QUATERNION (ground truth for logs and tools); divides hil_rate_hz
  speed_factor: 1                # lockstep pacing when started by hand: 1 = real time, N, or "max"
  silence_warning_s: 1.0         # lockstep: warn (once per silence) after this long without a reply
  # Failsafes (docs/failsafes.md). Lockstep: no reply to a tick for this long (wall time)
  # and the SITL gives up: one line, exit code 5. Real time: no actuator message for
  # esc_timeout_ms (wall time) and the ESCs stop the motors, as real ESCs do without a
  # signal (they follow again on the next message).
  lockstep_timeout_s: 10.0
  esc_timeout_ms: 100.0
  # Real time: a tick this SITL itself starts more than this late (its process was held off:
  # a frozen virtual machine, an overloaded host) pauses the simulated world for the lost wall
  # time instead of catching up in a burst the controller could not answer; the ESC timer
  # pauses with it (counted: clock_pauses, paused_s in sitl_summary.json).
  realtime_max_lag_ms: 20.0
  # Freewheeling start: how long the SITL waits for the reply to a tick before stepping
  # without one, until the first reply arrives. The controller connects only once it is
  # built, so it normally answers tick 0 well inside this and lockstep starts at t = 0
  # (which keeps a run identical to `foldquad sim`).
  freewheel_reply_wait_s: 0.5
  # Lockstep with an actuator delay of at least one tick (--latency-ms minus its jitter >= the
  # tick, e.g. the laggy_bus target): step the physics t_k -> t_k+1 and build tick k+1's messages
  # while the controller computes its reply to tick k, not after it (both cores at work; the same
  # flight, byte for byte; a failure the controller forwards applies one tick later). false: one
  # after the other always (docs/mavlink.md, "Pipelined lockstep").
  lockstep_pipeline: true
  home: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
  # The sensors (foldquad_sitl/sensor_suite.py; figures and sources in docs/estimation.md,
  # "Sensor models"). IMU, barometer and magnetometer go in every HIL_SENSOR (one reading
  # per HIL tick, valid at the tick); GPS and motion capture at their own rate_hz (which
  # divides link.hil_rate_hz), each delivered latency_ms (a whole number of HIL ticks) after
  # its time of validity. Each sensor draws from its own seeded stream.
  imu:                                      # at the geometric centre, FRD
    part: Bosch BMI088
    gyro_noise_density_rad_s_sqrt_hz: 2.44e-4   # 0.014 deg/s/sqrt(Hz) (data sheet)
    gyro_bias_instability_rad_s: 9.7e-6         # 2 deg/h bias stability (data sheet)
    gyro_turn_on_bias_rad_s: 2.6e-3             # per-run offset left by calibration: 0.015 deg/s/K x 10 K
    gyro_range_rad_s: 34.9                      # +-2000 deg/s full scale
    accel_noise_density_m_s2_sqrt_hz: 1.57e-3   # 160 ug/sqrt(Hz) (data sheet, +-3 g)
    accel_bias_instability_m_s2: 3.9e-4         # 40 ug (not on the data sheet: a typical MEMS figure)
    accel_turn_on_bias_m_s2: 0.0196             # 0.2 mg/K x 10 K
    accel_range_m_s2: 235.4                     # +-24 g full scale
    bias_correlation_time_s: 100.0              # Gauss-Markov drift (its Allan deviation peaks at ~190 s)
  baro:
    part: TE MS5611-01BA03
    noise_hpa: 0.012                  # RMS resolution at OSR 4096 (data sheet), ~10 cm
    drift_hpa: 0.06                   # slow wander in flight (~0.5 m), Gauss-Markov
    drift_correlation_time_s: 300.0
    turn_on_offset_hpa: 1.5           # absolute accuracy +-1.5 mbar (data sheet), ~12 m, constant per run
    temperature_c: 15.0
  gps:                                # HIL_GPS
    receiver: u-blox NEO-M9N
    rate_hz: 10
    latency_ms: 110.0                 # = PX4's EKF2_GPS_DELAY default for u-blox receivers
    horizontal_drift_m: 1.27          # 1.5 m CEP (data sheet) / 1.1774, per axis, Gauss-Markov
    vertical_drift_m: 2.5
    drift_correlation_time_s: 600.0
    horizontal_noise_m: 0.1           # white, per fix
    vertical_noise_m: 0.2
    horizontal_velocity_noise_m_s: 0.05   # velocity accuracy 0.05 m/s (data sheet)
    vertical_velocity_noise_m_s: 0.1
    satellites_visible: 16
  mocap:                              # VISION_POSITION_ESTIMATE: pose of the GC
    system: optical motion capture (Vicon/OptiTrack class)
    rate_hz: 100
    latency_ms: 10.0                  # exposure -> vehicle (processing + radio)
    position_noise_m: 0.001           # 1 mm per axis
    attitude_noise_rad: 0.00175       # 0.1 deg per axis
  # The flight battery (foldquad_sitl/battery.py): a 3S 2200 mAh LiPo, the usual pack of a
  # 1 kg quadrotor. Power per rotor by momentum theory, P = T^1.5 / (FM sqrt(2 rho pi r^2)),
  # through the motor/ESC efficiency; terminal voltage = OCV(charge) - I R. Depleted (charge
  # 0 or loaded voltage under the cut-off) = the ESCs cut the motors. Sent to the controller
  # as BATTERY_STATUS at status_rate_hz (divides link.hil_rate_hz).
  battery:
    cells: 3
    capacity_mah: 2200.0
    internal_resistance_ohm: 0.045   # pack + leads (3 x ~12 mOhm cells, 10 mOhm wiring)
    initial_charge: 1.0              # fraction at start-up
    cutoff_v_per_cell: 3.0           # ESC low-voltage cut-off, V per cell under load
    rotor_radius_m: 0.0635           # 5-inch propellers (fits the 0.15 m arms)
    figure_of_merit: 0.65
    drive_efficiency: 0.8            # motor x ESC, mechanical / electrical power
    avionics_power_w: 2.0            # flight computer, receiver, servos at rest
    status_rate_hz: 10
  # HIL_SENSOR xmag/ymag/zmag: the earth's field at home rotated into the body, plus a turn-on
  # bias and white noise (its own random stream, as before the other sensors were added).
  magnetometer:
    earth_field_ned_gauss: [0.2131, 0.0112, 0.4299]   # WMM 2025 at home (Zurich): decl. +3 deg, incl. 63.6 deg, 0.48 G
    noise_gauss: 0.002
    bias_gauss: 0.005
  # Injected faults (MAV_CMD_INJECT_FAILURE, scenario faults:), docs/failsafes.md
  faults:
    servo_slow_fraction: 0.05      # a SLOW servo moves at this fraction of servo_rate_limit (450 deg/s -> 22.5 deg/s)
