# Issue 16's first target: mass +-10 %, CoG +-5 and +-10 mm and a steady 5 m/s wind, one at a time and
# together, in the hover (X -> H -> Y -> T; bounds |e| < 4/4/2 cm, |tau| < 0.1 N m), flown by the
# paper's controller and by `default`. The plant flies the true airframe, the controller and the
# SITL's mixer the nominal one. 2 controllers x 2 winds x 3 masses x 5 CoGs = 60 runs, the wind
# from a direction drawn once (the same for every run).
# `foldquad campaign configs/campaigns/real_airframe.yaml --out runs/campaign-real_airframe`
name: real_airframe
description: hover vs mass +-10 %, CoG +-5/10 mm along x, 5 m/s wind, paper vs default
base:
  estimator: truth           # the figures in the docs were flown on the truth (the EKF, the default since issue 17: estimator.yaml)
  scenario: hover
grid:
  controller: [paper, default]
  wind_speed_m_s: [0.0, 5.0]
  mass_error: [-0.1, 0.0, 0.1]
  cog_error_x_m: [-0.01, -0.005, 0.0, 0.005, 0.01]
samples:
  count: 1
  seed: 16
  factors:
    wind_direction_deg: {uniform: [0.0, 360.0]}
