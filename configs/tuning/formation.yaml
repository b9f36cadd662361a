# Formation manager of the controller (firmware_model/flight_controller.py).
formation_manager:
  # Default duration of a formation change: the servo targets are ramped linearly from the
  # current arm angles to the new formation's over this time (a MAVLink formation command's
  # param2 overrides it; 0 there = this default). Measured: with the servos' own 0.2 s for
  # 90 deg, the 25 ms motor lag cannot follow the hover-thrust redistribution of Y -> T and
  # the pitch-torque error exceeds the MPC's 0.1 N m limit (pitch 50 deg, 6 m excursion).
  transition_time_s: 2.0
  # The change counts as complete when every arm is within this of its target.
  arrival_tolerance_deg: 1.0
