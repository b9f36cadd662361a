# Failure detector of the controller (firmware_model/control/failure_detector.py, docs/failsafes.md).
# It judges only what the controller measures: ACTUATOR_OUTPUT_STATUS motor thrusts and arm
# angles against its own commands.
failure_detector:
  motor_check_enabled: 1        # FD_ACT_EN: 1 = detect motor failures (as PX4's FD_ACT_EN)
  motor_action: 2               # FD_MOT_ACT: 0 warning only, 1 land, 2 terminate (disarm: PX4's action)
  # A motor has failed when its measured thrust stays below motor_thrust_ratio x the thrust the
  # command asks of it (M(theta)^-1 wrench, clipped, through the 25 ms motor lag) for
  # motor_detect_time_s, while that expectation is above motor_min_expected_n. A healthy motor
  # tracks its expectation to a few percent; an OFF one falls below 20 % within 40 ms (ln 5 x 25 ms).
  motor_thrust_ratio: 0.2
  motor_min_expected_n: 0.5
  motor_detect_time_s: 0.1      # FD_MOT_TOUT: detection ~0.14 s after the motor stops (< 0.5 s)
  # The measured thrusts are compared with the expectation at the time their sample was taken
  # (ACTUATOR_OUTPUT_STATUS time_usec; older than the tick under sensor latency), from a history
  # of the expectation this long; older samples are not judged.
  motor_history_s: 1.0
  # Commands further apart than motor_command_gap_s (a controller stall): the ESCs may have cut
  # the motors (their signal timeout, sitl.yaml esc_timeout_ms 100 ms; keep this well below it).
  # The detector then starts again from the measured thrusts and judges only samples taken
  # motor_resume_time_s after the stream is back (4 x the 25 ms motor lag: spun up to 98 %).
  motor_command_gap_s: 0.05
  motor_resume_time_s: 0.1
  # An arm still off its formation target (by more than the arrival tolerance) this long after
  # the servo ramp ended does not follow its servo: the controller flies on the measured angles.
  servo_detect_time_s: 1.0      # FD_SRV_TOUT
  # Attitude failure (PX4's FD_FAIL_*, defaults PX4's): the estimated roll or pitch beyond its
  # limit for its trigger time while armed. Action as PX4's commander: within COM_LKDOWN_TKO s of
  # arming a lockdown (disarm), later flight termination (motors off, no re-arming until the
  # controller restarts); CBRK_FLIGHTTERM 121212 (PX4's default) makes the latter a warning only.
  # This vehicle ships 0 (terminate): it has no RC pilot to recover a flipped vehicle by hand.
  fail_roll_deg: 60             # FD_FAIL_R, deg (0 = off)
  fail_pitch_deg: 60            # FD_FAIL_P, deg (0 = off)
  fail_roll_trigger_s: 0.3      # FD_FAIL_R_TTRI, s
  fail_pitch_trigger_s: 0.3     # FD_FAIL_P_TTRI, s
  lockdown_takeoff_s: 3.0       # COM_LKDOWN_TKO, s
  cbrk_flightterm: 0            # CBRK_FLIGHTTERM: 0 terminate, 121212 warn only
