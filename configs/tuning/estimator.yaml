# The onboard EKF (firmware_model/estimation/, docs/estimation.md). Names of the MAVLink
# parameters (EKF2_*) in firmware_model/estimation/params.py; a missing key keeps its default.
ekf:
  # IMU (the SITL's: configs/sitl.yaml sensors); EKF2 ships 0.015 rad/s and 0.35 m/s^2 for vibrating airframes
  gyro_noise_rad_s: 0.004
  accel_noise_m_s2: 0.05
  gyro_bias_noise_rad_s2: 0.0001
  accel_bias_noise_m_s3: 0.001
  # motion capture: the SITL's mocap (10 ms latency, millimetre noise)
  ev_delay_ms: 10.0
  ev_pos_noise_m: 0.003
  ev_att_noise_rad: 0.005
  ev_pos_gate_sd: 5.0
  ev_att_gate_sd: 5.0
  # GNSS: EKF2's defaults
  gps_delay_ms: 110.0
  gps_pos_noise_m: 0.5
  gps_vel_noise_m_s: 0.3
  delay_max_ms: 200.0
