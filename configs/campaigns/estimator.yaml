# How does flying on the onboard EKF (motion capture, the default since issue 17) instead of the
# SITL's truth change the paper's results? The hover (X -> H -> Y -> T every 15 s; |e| < 4/4/2 cm,
# |tau| < 0.1 N m) and the square (|tau_x|, |tau_y| < 0.02 N m, every corner), flown by the
# paper's cascade and by `default`, each on the truth (+ the scenario's estimate noise, the
# paper's setup) and on the EKF, 3 seeds: 2 x 2 x 2 x 3 = 24 runs, paired over the estimator.
# GPS against motion capture: estimator_gps.yaml. Answer: README, docs/results.md.
# `foldquad campaign configs/campaigns/estimator.yaml --out runs/campaign-estimator`
name: estimator
description: hover and square, paper and default, on the truth vs the EKF (motion capture), 3 seeds
runner: sim
timeout_s: 900
base:
  aiding: mocap
grid:
  scenario: [hover, square]
  controller: [paper, default]
  estimator: [truth, ekf]
  seed: [1, 2, 3]
