# Foldable quadrotor of the paper (Papadimitriou & Nikolakopoulos): 1 kg, 0.15 m arms.
# Motor numbering as the paper: 1 front-right, 2 rear-right, 3 rear-left, 4 front-left.
# Frame: body FRD with origin at the geometric centre; arm angle 0 deg = arm sideways,
# 90 deg = arm along the body axis (see foldquad_core/geometry.py).
# The component masses, body half-dimensions and body inertia below are FITTED to the
# paper's CAD inertia table with `foldquad airframe fit --fix mass_arm_kg=0.02` (arm tube +
# servo horn held at 20 g; every table entry within 1 %, T hover 3.51/1.39 N). Refit with your own table.
mass_body_kg: 0.863708
mass_arm_kg: 0.02
mass_motor_kg: 0.014073
body_half_length_m: 0.081871
body_half_width_m: 0.08923
arm_length_m: 0.15
motor_height_m: 0.0
body_inertia_kgm2: [0.00036263, 0.00090128, 0.00048821]
# the body's own CoG relative to the geometric centre, FRD, m (its mass sits there); optional, default 0
body_cog_offset_m: [0.0, 0.0, 0.0]
# Motor command is thrust in N; the rotor coefficient only converts thrust to rotor speed
# for reporting. Yaw reaction torque = yaw_moment_coefficient_m * thrust (kappa in eq. 5).
rotor_thrust_coefficient_n_s2_rad2: 1.5e-5
yaw_moment_coefficient_m: 0.016
motor_thrust_min_n: 0.0
motor_thrust_max_n: 6.0
motor_time_constant_s: 0.025
servo_min_deg: 0.0
servo_max_deg: 90.0
servo_rate_limit_deg_s: 450.0
servo_time_constant_s: 0.03
drag_coefficient_n_s_m: 0.01
formations:
  X: {arm_angles_deg: [45, 45, 45, 45], inertia_table_kgm2: [0.004233, 0.004380, 0.007834]}
  H: {arm_angles_deg: [0, 0, 0, 0], inertia_table_kgm2: [0.005885, 0.001812, 0.006918]}
  Y: {arm_angles_deg: [45, 0, 0, 45], inertia_table_kgm2: [0.005042, 0.003096, 0.007369]}
  T: {arm_angles_deg: [0, 90, 90, 0], inertia_table_kgm2: [0.003654, 0.003917, 0.006792]}
