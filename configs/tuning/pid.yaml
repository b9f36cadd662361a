# The PID baseline (controller: pid, firmware_model/control/pid/): PX4's multicopter cascade.
# Keys are the fields of PositionPidTuning / AttitudePTuning / RatePidTuning
# (firmware_model/control/pid/tuning.py); each is the MAVLink parameter named beside it, in
# PX4's units (rate gains on PX4's normalised torque: 1 = 3.19 N·m roll/pitch, 0.384 N·m yaw
# on this airframe's X formation). A key left out keeps PX4's default.
#
# Tuned for this airframe by tools/tune_pid.py (docs/pid.md has the grid and its figure): PX4's
# stock rate gains fly X but oscillate in H (pitch inertia 2.4x smaller: |tau_y| 1.40 N m, 0.90 m
# altitude loss) and their torque noise breaks the 0.03 N m/tick rate bound; over K 1 ... 0.25 x
# I 0.2 ... 2 the best (worst measured/bound 0.55, every bound kept) is the grid's corner:
# MC_*RATE_K 0.25 (P, I and D a quarter of PX4's) with MC_*RATE_I 2.0 (0.5 after K: the
# integrator takes up a formation change's CoG shift).
position: {}
attitude: {}
rate:
  roll_rate_k: 0.25      # MC_ROLLRATE_K (PX4: 1)
  pitch_rate_k: 0.25     # MC_PITCHRATE_K (PX4: 1)
  roll_rate_i: 2.0       # MC_ROLLRATE_I (PX4: 0.2)
  pitch_rate_i: 2.0      # MC_PITCHRATE_I (PX4: 0.2)
