# The onboard EKF (firmware_model/estimation/, docs/estimation.md). Names of the MAVLink
# parameters (EKF2_*) in firmware_model/estimation/params.py; a missing key keeps its default.
ekf:
  # IMU: the gyro near the SITL's BMI088 (0.014 deg/s/sqrt(Hz) at 100 Hz = 0.0024 rad/s; EKF2 ships 0.015).
  # The accelerometer at EKF2's 0.35 m/s^2: 0.05 (its white noise) let the lever-arm transients of a
  # formation change tilt the estimate by 0.3 deg (docs/estimation.md)
  gyro_noise_rad_s: 0.004
  accel_noise_m_s2: 0.35
  # while the arms move: the SITL's IMU samples the lever-arm terms of the servos' rate-limit corners
  # at one instant; 1.0 m/s^2 keeps the hover's X -> T change at 34 mm (0.35 throughout: 45 mm, > 40)
  accel_noise_arms_moving_m_s2: 1.0
  gyro_bias_noise_rad_s2: 0.0001
  accel_bias_noise_m_s3: 0.001
  # motion capture: the SITL's mocap (10 ms latency, 1 mm and 0.1 deg noise)
  ev_delay_ms: 10.0
  ev_pos_noise_m: 0.003
  ev_att_noise_rad: 0.002
  ev_pos_gate_sd: 5.0
  ev_att_gate_sd: 5.0
  # GNSS: EKF2's defaults
  gps_delay_ms: 110.0
  gps_pos_noise_m: 0.5
  gps_vel_noise_m_s: 0.3
  delay_max_ms: 200.0
