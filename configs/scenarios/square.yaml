# The paper's second simulation: a square path with formation cycling, one change close to
# a turn. Square: 4 m side at 2 m altitude, flown at 0.5 m/s (corners are waypoints where
# the reference stops), starting and ending at the take-off point. Formation changes by
# simulation time: X -> H as the vehicle arrives at the first corner (the change close to a
# turn), H -> Y, Y -> T and T -> X in the middle of the next three sides (each change takes
# 3 s, configs/tuning/formation.yaml). The mission version is configs/missions/square_4m.*,
# flown through the ground station by the `square_mission` scenario.
name: square
description: 4 m square at 2 m altitude, 0.5 m/s, X -> H (at a corner) -> Y -> T -> X (mid-side)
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
  - {position_ned_m: [4.0, 0.0, -2.0], acceptance_radius_m: 0.15}    # corner 1, reached ~19.5 s
  - {position_ned_m: [4.0, 4.0, -2.0], acceptance_radius_m: 0.15}    # corner 2, ~29.5 s
  - {position_ned_m: [0.0, 4.0, -2.0], acceptance_radius_m: 0.15}    # corner 3, ~39.5 s
  - {position_ned_m: [0.0, 0.0, -2.0], hold_time_s: 3.0, acceptance_radius_m: 0.15}
formation_schedule:
  - {time_s: 19.0, formation: H}     # arriving at corner 1 (0.06 m before it)
  - {time_s: 24.5, formation: Y}     # mid side 2
  - {time_s: 34.0, formation: T}     # mid side 3
  - {time_s: 45.0, formation: X}     # mid side 4
acceptance:
  all_waypoints_reached: true
  torque_max_abs_nm: [0.02, 0.02, 0.02]      # the paper: |tau_x|, |tau_y| < 0.02 N m, tau_z ~ 0
  max_constraint_violations: 0
