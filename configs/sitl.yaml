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
  # Freewheeling start: how long the SITL waits for the reply to a tick before stepping
  # without one, until the first reply arrives. The controller connects only once it is
  # built, so it normally answers tick 0 well inside this and lockstep starts at t = 0
  # (which keeps a run identical to `foldquad sim`).
  freewheel_reply_wait_s: 0.5
  home: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
  sensors:
    accel_noise_m_s2: 0.02
    accel_bias_m_s2: 0.05
    gyro_noise_rad_s: 0.002
    gyro_bias_rad_s: 0.001
    baro_noise_hpa: 0.01
    baro_bias_hpa: 0.1
    temperature_c: 15.0
  # HIL_SENSOR xmag/ymag/zmag: the earth's field at home rotated into the body, plus a turn-on
  # bias and white noise (its own random stream, so the IMU/baro draws above are unchanged).
  magnetometer:
    earth_field_ned_gauss: [0.2131, 0.0112, 0.4299]   # WMM 2025 at home (Zurich): decl. +3 deg, incl. 63.6 deg, 0.48 G
    noise_gauss: 0.002
    bias_gauss: 0.005
  # Injected faults (MAV_CMD_INJECT_FAILURE, scenario faults:), docs/failsafes.md
  faults:
    servo_slow_fraction: 0.05      # a SLOW servo moves at this fraction of servo_rate_limit (450 deg/s -> 22.5 deg/s)
