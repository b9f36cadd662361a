# The paper's second simulation: a square path with formation cycling, one change close to
# a turn. Square: 4 m side at 2 m altitude, flown at 0.5 m/s (corners are waypoints where
# the reference stops), starting and ending at the take-off point.
name: square
description: 4 m square at 2 m altitude, 0.5 m/s, X -> H -> Y -> T -> X along the path
duration_s: 55.0
seed: 2
airframe: foldquad
initial_formation: X
start_position_ned_m: [0.0, 0.0, 0.0]
cruise_speed_m_s: 0.5
# The paper adds state noise in the hover simulation only; the square is flown on the
# exact state (set noise here to study both together).
estimate_noise: {position_m: 0.0, velocity_m_s: 0.0, attitude_rad: 0.0, rate_rad_s: 0.0}
settle_time_s: 8.0
waypoints:
  - {position_ned_m: [0.0, 0.0, -2.0], hold_time_s: 2.0, acceptance_radius_m: 0.15}
  - {position_ned_m: [4.0, 0.0, -2.0], acceptance_radius_m: 0.15, formation: H}   # at a corner
  - {position_ned_m: [4.0, 4.0, -2.0], acceptance_radius_m: 0.15, formation: Y}   # at a corner
  - {position_ned_m: [0.5, 4.0, -2.0], acceptance_radius_m: 0.15, formation: T}   # 0.5 m before the turn
  - {position_ned_m: [0.0, 4.0, -2.0], acceptance_radius_m: 0.15}
  - {position_ned_m: [0.0, 0.0, -2.0], hold_time_s: 3.0, acceptance_radius_m: 0.15, formation: X}
acceptance:
  all_waypoints_reached: true
  # The MPC's own constraint. The paper reports |tau_x|, |tau_y| < 0.02 N m on its square; we
  # measure up to ~0.07 N m at segment starts and formation changes (README: known gaps).
  torque_max_abs_nm: [0.1, 0.1, 0.1]
  max_constraint_violations: 0
