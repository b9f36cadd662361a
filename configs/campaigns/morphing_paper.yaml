# The paper's scheme on the grid of morphing.yaml (its baseline; the morphing preview is a part
# of the default controller only). 2 scenarios x 3 ramps x 2 models x 4 seeds = 48 runs.
# `foldquad campaign configs/campaigns/morphing_paper.yaml --out runs/campaign-morphing_paper`
name: morphing_paper
description: paper at fast changes, switching and LPV (the baseline of morphing.yaml)
runner: sim
timeout_s: 600
base:
  estimator: truth           # the figures in the docs were flown on the truth (the EKF, the default since issue 17: estimator.yaml)
  controller: paper
grid:
  scenario: [hover, square]
  ramp_time_s: [0.25, 0.5, 1.0]
  model_mode: [switching, lpv]
  seed: [1, 2, 3, 4]
