# The paper's first simulation: take off, hold (0, 0) at 2 m altitude, switch formation
# every 15 s X -> H -> Y -> T, with additive noise on the state estimate fed back.
name: hover
description: take off to 2 m, hold, formation change every 15 s (X, H, Y, T)
duration_s: 65.0
seed: 1
airframe: foldquad
initial_formation: X
start_position_ned_m: [0.0, 0.0, 0.0]     # on the ground
# Additive Gaussian noise on the state estimate the controller flies on (sigma per axis).
estimate_noise:
  position_m: 0.002
  velocity_m_s: 0.005
  attitude_rad: 0.002
  rate_rad_s: 0.005
settle_time_s: 8.0         # error statistics start here (take-off is over by ~5 s)
waypoints:
  - {position_ned_m: [0.0, 0.0, -2.0], hold_time_s: 60.0, acceptance_radius_m: 0.1}
formation_schedule:
  - {time_s: 15.0, formation: H}
  - {time_s: 30.0, formation: Y}
  - {time_s: 45.0, formation: T}
acceptance:
  position_error_max_m: {x: 0.04, y: 0.04, z: 0.02}   # the paper's bounds
  torque_max_abs_nm: [0.1, 0.1, 0.1]
  motor_thrust_mean_n:
    T: [3.5, 1.4, 1.4, 3.5]                          # the paper's T-formation figures
  motor_thrust_tolerance_n: 0.2
  max_constraint_violations: 0
