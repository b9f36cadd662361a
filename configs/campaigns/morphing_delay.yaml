# The morphing preview's servo delay (MPC_MORPH_DLY): how long after a formation command the
# servos start, so the attitude MPC meets the change's lag torque ahead (the ramp keeps its
# duration; the change ends that much later). default with the preview, switching model,
# 2 scenarios x 3 ramps x 4 delays x 4 seeds = 96 runs (~5 min on 2 workers).
# `foldquad campaign configs/campaigns/morphing_delay.yaml --out runs/campaign-morphing_delay`
name: morphing_delay
description: the morphing preview with the servos started 0-200 ms after the command
runner: sim
timeout_s: 600
base:
  estimator: truth           # the figures in the docs were flown on the truth (the EKF, the default since issue 17: estimator.yaml)
  controller: default
  morph_preview: 1
  model_mode: switching
grid:
  scenario: [hover, square]
  ramp_time_s: [0.25, 0.5, 1.0]
  morph_servo_delay_ms: [0.0, 50.0, 100.0, 200.0]
  seed: [1, 2, 3, 4]
