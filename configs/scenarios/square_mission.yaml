# The paper's square with formation cycling, flown THROUGH THE GROUND-STATION INTERFACE
# (see hover_mission.yaml for how `foldquad run` does it). The mission (configs/missions/
# square_4m.plan): take off to 2 m, 1 m/s, X, hold 2 s at (0, 0), corners (4, 0) H,
# (4, 4) Y, 0.5 m before (0, 4) T (the change close to a turn), (0, 4), back to (0, 0)
# holding 2 s, X, land. About 95 s of simulation to the landing (measured); duration_s leaves room for the ground
# station's latency before arming at --speed max.
# settle_time_s counts from the mission start; statistics end where the landing begins.
# `waypoints` repeat the path for the in-process `foldquad sim` (the MAVLink run ignores them).
name: square_mission
description: 4 m square at 2 m with X -> H -> Y -> T -> X, as a MAVLink mission (1 m/s)
mission: missions/square_4m.plan
duration_s: 140.0
seed: 2
airframe: foldquad
initial_formation: X
start_position_ned_m: [0.0, 0.0, 0.0]
cruise_speed_m_s: 1.0
estimate_noise: {position_m: 0.0, velocity_m_s: 0.0, attitude_rad: 0.0, rate_rad_s: 0.0}
settle_time_s: 8.0
waypoints:
  - {position_ned_m: [0.0, 0.0, -2.0], hold_time_s: 2.0, acceptance_radius_m: 0.15}
  - {position_ned_m: [4.0, 0.0, -2.0], acceptance_radius_m: 0.15, formation: H}
  - {position_ned_m: [4.0, 4.0, -2.0], acceptance_radius_m: 0.15, formation: Y}
  - {position_ned_m: [0.5, 4.0, -2.0], acceptance_radius_m: 0.15, formation: T}
  - {position_ned_m: [0.0, 4.0, -2.0], acceptance_radius_m: 0.15}
  - {position_ned_m: [0.0, 0.0, -2.0], hold_time_s: 3.0, acceptance_radius_m: 0.15, formation: X}
acceptance:
  all_waypoints_reached: true     # every mission item reached (MISSION_ITEM_REACHED on the vehicle)
  torque_max_abs_nm: [0.1, 0.1, 0.1]
  max_constraint_violations: 0
