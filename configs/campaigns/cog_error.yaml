# Model mismatch in the CoG: the plant's CoG moved along body x (forward) against the
# controller's nominal airframe. 8 in-process hovers (X->H->Y->T), CoG error -20 ... +20 mm.
# `foldquad campaign configs/campaigns/cog_error.yaml --out runs/campaign-cog_error`
name: cog_error
description: hover with the true CoG -20 ... +20 mm along body x (switching MPC)
base:
  estimator: truth           # the figures in the docs were flown on the truth (the EKF, the default since issue 17: estimator.yaml)
  scenario: hover
  controller: paper          # the paper's cascade (docs/results.md); default's in real_airframe.yaml
  model_mode: switching
grid:
  cog_error_x_m: [-0.02, -0.01, -0.005, 0.0, 0.005, 0.01, 0.015, 0.02]
