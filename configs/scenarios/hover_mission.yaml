# The paper's hover with formation changes every 15 s, flown THROUGH THE GROUND-STATION
# INTERFACE: `foldquad run --scenario hover_mission` starts foldquad-sitl with this file
# (plant, start position, state noise, duration) and foldquad-fc without a scenario, then
# uploads `mission` over MAVLink, arms, sets AUTO.MISSION and follows it to the landing
# (foldquad/run/orchestrator.py, ground_station_step). The mission (configs/missions/
# hover_formations.plan): take off to 2 m, X, hold, then loiter 15 s / change formation
# (H, Y, T), loiter 15 s, land.
#
# Timing: the SITL runs duration_s of simulation time whatever the ground station does;
# at --speed max the ground station's wall-clock latency before arming can cost ~10-25 s of
# simulation, so the duration leaves that room after the ~80 s mission.
# settle_time_s counts from the mission start (AUTO.MISSION accepted); the statistics end
# where the final landing begins (foldquad/run/orchestrator.py docstring).
# `waypoints` and `formation_schedule` are the same flight for the in-process `foldquad
# sim` (which does not use the mission); the MAVLink run ignores them.
name: hover_mission
description: hover at 2 m with a formation change every 15 s (X, H, Y, T), as a MAVLink mission
mission: missions/hover_formations.plan
duration_s: 150.0
seed: 1
airframe: foldquad
initial_formation: X
start_position_ned_m: [0.0, 0.0, 0.0]
estimate_noise:
  position_m: 0.002
  velocity_m_s: 0.005
  attitude_rad: 0.002
  rate_rad_s: 0.005
settle_time_s: 8.0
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
  all_waypoints_reached: true                        # every mission item reached
  max_constraint_violations: 0
