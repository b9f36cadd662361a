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
  home: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
  sensors:
    accel_noise_m_s2: 0.02
    accel_bias_m_s2: 0.05
    gyro_noise_rad_s: 0.002
    gyro_bias_rad_s: 0.001
    baro_noise_hpa: 0.01
    baro_bias_hpa: 0.1
    temperature_c: 15.0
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
  # bias and white noise (its own random stream, so the IMU/baro draws above are unchanged).
  magnetometer:
    earth_field_ned_gauss: [0.2131, 0.0112, 0.4299]   # WMM 2025 at home (Zurich): decl. +3 deg, incl. 63.6 deg, 0.48 G
    noise_gauss: 0.002
    bias_gauss: 0.005
  # Injected faults (MAV_CMD_INJECT_FAILURE, scenario faults:), docs/failsafes.md
  faults:
    servo_slow_fraction: 0.05      # a SLOW servo moves at this fraction of servo_rate_limit (450 deg/s -> 22.5 deg/s)
