# How short can a formation change be? Every change of the hover (X -> H -> Y -> T every 15 s)
# and of the square (X -> H at a corner, then H -> Y -> T -> X mid-side) ramped over
# 0.2 s (the servos' own 90 deg at 450 deg/s) ... 3 s (the default), smoothstep profile,
# with the switching model (swapped when the change is commanded) and the LPV model
# (scheduled on the measured arms). 2 scenarios x 9 ramps x 2 modes x 2 seeds = 72 runs.
# `foldquad campaign configs/campaigns/ramp_time.yaml --out runs/campaign-ramp_time`
name: ramp_time
description: formation ramps 0.2-3 s, switching vs LPV, hover and square
runner: sim
timeout_s: 600
base:
  estimator: truth           # the figures in the docs were flown on the truth (the EKF, the default since issue 17: estimator.yaml)
  controller: paper          # the paper's cascade (docs/results.md); default's in morphing.yaml
grid:
  scenario: [hover, square]
  ramp_time_s: [0.2, 0.3, 0.5, 0.75, 1.0, 1.5, 2.0, 2.5, 3.0]
  model_mode: [switching, lpv]
  seed: [1, 2]
