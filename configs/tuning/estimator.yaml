# The onboard EKF (firmware_model/estimation/, docs/estimation.md). Names of the MAVLink
# parameters (EKF2_*) in firmware_model/estimation/params.py; a missing key keeps its default.
ekf:
  # IMU: the gyro near the SITL's BMI088 (0.014 deg/s/sqrt(Hz) at 100 Hz = 0.0024 rad/s; EKF2 ships 0.015).
  # The accelerometer at 0.05 m/s^2 (3x the BMI088's 0.016 per 100 Hz sample), also while the arms
  # move. EKF2's 0.35 and 1.0 while the arms moved were set against an IMU that sampled the lever arm
  # at one instant (aliasing the servos' rate-limit corners); since the SITL's IMU gives the mean over
  # the tick they only widened the filter: its velocity followed the motion capture's 1 mm noise
  # (2.2 mm/s RMS on the square), which the position MPC turns into roll/pitch setpoint steps of up
  # to 1.8 deg (docs/estimation.md, "Flying the square on the EKF").
  gyro_noise_rad_s: 0.004
  accel_noise_m_s2: 0.05
  accel_noise_arms_moving_m_s2: 0.05
  gyro_bias_noise_rad_s2: 0.0001
  accel_bias_noise_m_s3: 0.001
  # the SITL's accelerometer is calibrated (turn-on residual 0.0196 m/s^2, 1 sigma): 0.05 = 2.5 sigma.
  # EKF2's 0.2 (an uncalibrated part) let the first second of flight learn the bias from the motion
  # capture, the velocity following its noise (square: 0.034 N m on pitch at 0.3 s)
  accel_bias_init_m_s2: 0.05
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
  # the checks before the EKF sets its origin at a fix (firmware_model/estimation/gps_origin.py): EKF2's
  # EKF2_REQ_EPH / EPV / NSATS; EKF2_REQ_GPS_H 0.5 s as PX4's SITL start-up sets it (10 s on hardware)
  gps_req_eph_m: 3.0
  gps_req_epv_m: 5.0
  gps_req_nsats: 6
  gps_req_health_s: 0.5
  delay_max_ms: 200.0
  # output predictor: EKF2's time constants. 0.05 / 0.1 s passed the delayed filter's velocity noise
  # (1-5 Hz) to the controller; 0.25 s smooths it with the IMU (square: setpoint steps 0.23 deg max)
  tau_vel_s: 0.25
  tau_pos_s: 0.25
