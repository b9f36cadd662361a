# Follow-up of robustness.yaml (every +-10 % mass run failed): how much mass error does the
# hover's 2 cm altitude bound take? 8 in-process hovers, mass error -2 % ... +2 %.
# `foldquad campaign configs/campaigns/mass_error.yaml --out runs/campaign-mass_error`
name: mass_error
description: hover with mass errors of -2 ... +2 % (switching MPC), the altitude bound
base:
  estimator: truth           # the figures in the docs were flown on the truth (the EKF, the default since issue 17: estimator.yaml)
  scenario: hover
  controller: paper          # the paper's cascade (docs/results.md): `default` removes the offset
  model_mode: switching
grid:
  mass_error: [-0.02, -0.01, -0.005, -0.0025, 0.0025, 0.005, 0.01, 0.02]
