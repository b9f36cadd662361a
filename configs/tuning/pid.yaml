# The PID baseline (controller: pid, firmware_model/control/pid/): PX4's multicopter cascade.
# Keys are the fields of PositionPidTuning / AttitudePTuning / RatePidTuning
# (firmware_model/control/pid/tuning.py); each is the MAVLink parameter named beside it, in
# PX4's units (rate gains on PX4's normalised torque: 1 = 3.19 N·m roll/pitch, 0.384 N·m yaw
# on this airframe's X formation). A key left out keeps PX4's default.
#
# Tuned for this airframe by tools/tune_pid.py (docs/control-pid.md has the sweep): PX4's stock
# rate gains fly X but oscillate in H (pitch inertia 2.4x smaller: |tau_y| 1.44 N·m, 0.89 m
# altitude loss) and their torque noise breaks the 0.03 N·m/tick rate bound; the rate loop's
# MC_*RATE_K 0.35 keeps every formation stable and the noise within it, and a larger rate I
# (MC_*RATE_I 1.2, i.e. 0.42 after K) takes up the CoG shift of a formation change.
position: {}
attitude: {}
rate:
  roll_rate_k: 0.35      # MC_ROLLRATE_K
  pitch_rate_k: 0.35     # MC_PITCHRATE_K
  roll_rate_i: 1.2       # MC_ROLLRATE_I
  pitch_rate_i: 1.2      # MC_PITCHRATE_I
