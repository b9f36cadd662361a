# Switching attitude MPC — paper values (Sec. "Simulation Results": Np = 40, Nc = 12,
# Ts = 0.01 s, Q, R, |du| <= 0.03, |u| <= 0.1). Read by
# firmware_model.control.attitude_mpc.load_attitude_mpc_tuning (section `attitude_mpc`).
# States [roll, pitch, yaw, roll/pitch/yaw Euler rates, torque x/y/z] (body FRD, ZYX Euler);
# input: body torque demand. The input is read in N·m (not normalised): the limits
# below are physical torques and R weighs (N·m)^2.

attitude_mpc:
  sample_time_s: 0.01               # Ts (paper 0.01 s), also the control period
  prediction_horizon_steps: 40      # Np: predicted states x_1 .. x_Np
  control_horizon_steps: 12         # Nc: free moves u_0 .. u_{Nc-1}, held after Nc
  # Torque lag tau_alpha of d(tau)/dt = (tau_d - tau)/tau_alpha; not given in the paper.
  # 0.025 s = the plant's motor time constant (airframe config).
  torque_time_constant_s: 0.025
  # Q on [roll, pitch, yaw (rad^-2), their rates ((rad/s)^-2), torques ((N m)^-2)]
  state_weights: [40.0, 40.0, 40.0, 80.0, 80.0, 80.0, 0.1, 0.1, 0.1]
  # R on [tau_x, tau_y, tau_z] demand, (N m)^-2; the held last move counts Np - Nc + 1 times
  input_weights: [80.0, 80.0, 120.0]
  torque_limit_nm: [0.1, 0.1, 0.1]          # |u| per axis
  torque_rate_limit_nm: [0.03, 0.03, 0.03]  # |u_k - u_{k-1}| per 0.01 s step; the first
                                            # move is measured against the last applied input
  # Hard bounds on predicted states x_1..x_Np, [lower, upper] in the state's unit, keyed by
  # roll_rad, pitch_rad, yaw_rad, roll_rate_rad_s, pitch_rate_rad_s, yaw_rate_rad_s,
  # torque_x_nm, torque_y_nm, torque_z_nm. Off by default (no rows are added); e.g.
  #   state_bounds: {roll_rad: [-0.6, 0.6], pitch_rad: [-0.6, 0.6]}
  # An infeasible bounded QP (state already outside) gives the fallback for that tick.
  state_bounds: {}
  # switching: one prebuilt model per formation, selected by name (the paper).
  # lpv: the model follows inertia_fn(measured arm angles); a new model is used when an
  # inertia moves by more than lpv_inertia_rebuild_tolerance (relative) from the active one.
  model_mode: switching
  lpv_inertia_rebuild_tolerance: 0.02
  initial_formation: X
  # daqp: dense active set, exact (default: meets 1e-6 N·m and the 100 us p99 target).
  # osqp: ADMM + polishing; needs the tight eps below to be within 1e-6 N·m.
  backend: daqp
  max_solver_iterations: 1000       # DAQP active-set iteration limit (a hit is a failure)
  # Measured worst input error over saturating sequences: eps 1e-7 -> 1.8e-6 N·m,
  # 1e-8 -> 3.3e-6, 1e-9 -> 9.8e-7, 1e-10 -> 8.8e-8 (polishing on).
  osqp_eps_abs: 1.0e-10
  osqp_eps_rel: 1.0e-10
  osqp_max_iterations: 20000
  # Reference trajectory over the horizon (the paper's x*_k is per step but not specified).
  # 0 = the setpoint held with zero rate references: with the paper's Q (rates weighted 2x
  # the angles) the optimum then creeps (time constant ~sqrt(80/40) = 1.4 s, measured 2.1 deg
  # of a 5 deg step after 3 s), too slow for the 10 Hz position loop. 0.1 s: x*_k goes from the
  # measured angles to the setpoint along a first-order path with matching rate references.
  reference_time_constant_s: 0.1
