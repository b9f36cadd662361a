# How robust are the paper's bounds to wind and a wrong model? The hover (X -> H -> Y -> T,
# noisy estimate; bounds |e| < 4/4/2 cm, |tau| < 0.1 N m, T motors 3.5/1.4 N) and the square
# (|tau_x|, |tau_y| < 0.02 N m, every corner reached), each flown with the controller's
# nominal airframe against a true one that is 10 % lighter/heavier and has 20 % less/more
# inertia, in 0, 1.5 and 3 m/s of wind, flown by the paper's controller and by `default` (issue 16):
# 2 x 2 x 3 x 3 x 3 grid points x 2 samples (noise seed and wind direction drawn once per sample,
# the same for every grid point, so the two controllers are paired) = 216 runs.
# `foldquad campaign configs/campaigns/robustness.yaml --out runs/campaign-robustness`
name: robustness
description: hover and square vs wind 0-3 m/s, mass +-10 %, inertia +-20 %, paper vs default controller
runner: sim
timeout_s: 600
base:
  estimator: truth           # the figures in the docs were flown on the truth (the EKF, the default since issue 17: estimator.yaml)
  model_mode: switching
grid:
  controller: [paper, default]
  scenario: [hover, square]
  wind_speed_m_s: [0.0, 1.5, 3.0]
  mass_error: [-0.1, 0.0, 0.1]
  inertia_error: [-0.2, 0.0, 0.2]
samples:
  count: 2
  seed: 11
  factors:
    seed: {integers: [0, 99999]}
    wind_direction_deg: {uniform: [0.0, 360.0]}
