# Formation manager of the controller (firmware_model/control/flight_controller.py).
formation_manager:
  # Default duration of a formation change: the servo targets are ramped (ramp_profile) from the
  # current arm angles to the new formation's over this time (a MAVLink formation command's
  # param2 overrides it; 0 there = this default). Measured: with the servos' own 0.2 s for
  # 90 deg, the 25 ms motor lag cannot follow the hover-thrust redistribution of Y -> T and
  # the pitch-torque error exceeds the MPC's 0.1 N m limit (pitch 50 deg, 6 m excursion).
  #
  # 3 s with a smoothstep profile (zero servo speed at both ends): the Y -> T change then moves
  # the hover thrust (1.6 -> 3.5 N on the front motors) gradually enough that the pitch torque
  # stays under the paper's 0.02 N m on the square (measured |tau_y| peaks at 3 s: linear 0.032,
  # smoothstep 0.018; at 2 s: 0.042 / 0.029 N m).
  transition_time_s: 3.0
  ramp_profile: smoothstep      # smoothstep | linear
  # The change counts as complete when every arm is within this of its target.
  arrival_tolerance_deg: 1.0
