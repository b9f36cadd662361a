# Position (trajectory-tracking) MPC — paper values (Sec. "Trajectory Tracking Simulation")
# on the linear model of Kamel et al. 2017 (ETH mav_control_rw). Read by
# firmware_model.control.position_mpc.load_position_mpc_tuning (section `position_mpc`) and
# firmware_model.control.reference_generator.load_reference_generator_tuning (section `reference_generator`).
# Frames: world NED, body FRD. The thrust channel of the QP is collective thrust per unit
# mass (m/s^2), as in mav_control_rw, so its weights do not change with the vehicle mass.

position_mpc:
  sample_time_s: 0.1           # prediction step (paper: 0.1 s)
  horizon_steps: 20            # N; inputs u_0..u_{N-1}, predicted states x_1..x_N
  # Q on [x, y, z, vx, vy, vz, roll, pitch] (m^-2, m^-2, m^-2, (m/s)^-2 x3, rad^-2 x2)
  state_weights: [40.0, 40.0, 60.0, 80.0, 80.0, 80.0, 0.1, 0.1]
  # R on the input deviation from the steady-state input:
  # [roll_cmd (rad^-2), pitch_cmd (rad^-2), thrust/mass ((m/s^2)^-2)]
  input_weights: [25.0, 25.0, 8.0]
  # The paper's "rate constraints" [0.3, 0.3, 0.0025]. By default they are penalty weights on
  # the per-step input change du_k = u_k - u_{k-1} (as in mav_control_rw; units rad^-2, rad^-2,
  # (m/s^2)^-2). With rate_limits_as_hard_constraints: true they become hard limits
  # |du_k| <= value per 0.1 s step (rad, rad, m/s^2 of thrust/mass) and no rate penalty is used.
  input_rate_values: [0.3, 0.3, 0.0025]
  rate_limits_as_hard_constraints: false
  roll_pitch_command_limit_deg: 12.0   # hard |roll_cmd|, |pitch_cmd| bound (paper: 12)
  # First-order closed-loop attitude model: d(angle)/dt = (gain * angle_cmd - angle) / tau.
  # Identified on the closed-loop attitude MPC + plant by `tools/identify_attitude.py --write`
  # (5 deg roll/pitch steps held at 10 Hz, every formation, no-delay first-order fit, R^2 ~0.99;
  # with a dead time the fit is tau 0.10 s + 45 ms delay, K 1.00).
  roll_time_constant_s: 0.1548
  pitch_time_constant_s: 0.1466
  roll_gain: 1.0509
  pitch_gain: 1.0446
  drag_coefficient_1_s: 0.01   # linear horizontal drag k_D (1/s): dv/dt = -k_D v + ...
  terminal_cost: riccati       # riccati (DARE solution of A, B, Q, R, as mav_control_rw) | stage (Q)
  tilt_compensation: true      # collective thrust = m * a_T / (cos roll * cos pitch), measured angles
  max_solver_iterations: 500   # DAQP active-set iteration limit (a hit counts as a failure)

reference_generator:
  cruise_speed_m_s: 1.0        # default segment speed (per-waypoint speed overrides it)
  max_acceleration_m_s2: 0.25  # along-path accel bound; 0.25 m/s^2 = 1.5 deg of tilt (gentle, as the paper's |tau| < 0.02 N m needs)
  default_acceptance_radius_m: 0.1
  # true: the reference stops at every waypoint before the next segment starts, so its
  # velocity is continuous through corners; false: advance once within the acceptance radius.
  stop_at_waypoints: true
  # Second-order prefilter (1/omega, s) on the reference windows (firmware_model/control/reference_smoother.py):
  # the trapezoid's acceleration steps become ramps, so the position MPC does not answer them
  # with roll/pitch command steps. 0 = off. Square, 0 -> 0.5 s: |tau_x| max 0.085 -> 0.010 N m.
  smoothing_time_constant_s: 0.5
