# The hover scenario with arm 2 stuck mid-way through the Y -> T change (issue 9): Y -> T starts
# at 45 s and moves arm 2 from 0 to 90 deg over 3 s (smoothstep); at 46.5 s it is at 45 deg and
# its servo sticks there. The controller sees the arm stop in ACTUATOR_OUTPUT_STATUS, declares
# the servo failed 1 s after the ramp (FD_SRV_TOUT) and flies on, on the measured arm angles
# (mixer; switching mode: the nearest formation's model, T).
name: hover_stuck_servo
description: hover with formation changes; arm 2 stuck at 45 deg in the middle of Y -> T
duration_s: 65.0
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
faults:
  - {time_s: 46.5, unit: servo, type: stuck, instance: 2}
acceptance:
  position_error_max_m: {x: 0.04, y: 0.04, z: 0.02}   # the paper's bounds, kept with the stuck arm
  torque_max_abs_nm: [0.1, 0.1, 0.1]
  max_constraint_violations: 0
