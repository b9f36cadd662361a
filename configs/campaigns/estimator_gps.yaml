# The EKF aided by GPS (u-blox M9N model, barometer height) against motion capture: the hover
# flown by `default` on each, 5 seeds (10 runs). Issue 17's GPS target: within 1.5 m horizontally
# and 1 m vertically (the paper's centimetre bounds need the motion capture). Answer: README,
# docs/results.md. `foldquad campaign configs/campaigns/estimator_gps.yaml --out runs/campaign-estimator-gps`
name: estimator_gps
description: hover on the EKF, motion capture vs GPS, default controller, 5 seeds
runner: sim
timeout_s: 900
base:
  scenario: hover
  controller: default
  estimator: ekf
grid:
  aiding: [mocap, gps]
  seed: [1, 2, 3, 4, 5]
