# Morphing awareness (issue 16, item 4): the default controller with and without the morphing
# preview (MPC_MORPH_EN: the attitude MPC predicts the torque the motors' 25 ms lag leaves out
# of a change's thrust redistribution; the preset's servos start 100 ms after the command,
# MPC_MORPH_DLY), with the per-formation switch and with the LPV model, at fast formation changes. The hover (X -> H -> Y -> T every 15 s; bounds 0.04/0.04/0.02 m)
# and the square (torque bound 0.02 N m), every change ramped over 0.25 / 0.5 / 1 s.
# 2 scenarios x 3 ramps x 2 previews x 2 models x 4 seeds = 96 runs (~5 min on 2 workers).
# The paper baseline of the same grid: morphing_paper.yaml.
# `foldquad campaign configs/campaigns/morphing.yaml --out runs/campaign-morphing`
name: morphing
description: default with and without the morphing preview, switching and LPV, fast changes
runner: sim
timeout_s: 600
base:
  estimator: truth           # the figures in the docs were flown on the truth (the EKF, the default since issue 17: estimator.yaml)
  controller: default
grid:
  scenario: [hover, square]
  ramp_time_s: [0.25, 0.5, 1.0]
  morph_preview: [0, 1]
  model_mode: [switching, lpv]
  seed: [1, 2, 3, 4]
