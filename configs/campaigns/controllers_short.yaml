# paper against default on the hover, reduced for a shared 2-core machine (issue 16): mass
# -10 / 0 / +10 %, wind 0 / 3 m/s (random direction per sample), 1 sample:
# 2 controllers x 3 x 2 = 12 runs. The full robustness.yaml (108 runs per controller) takes
# `controller: [paper, default]` in its grid the same way.
# `foldquad campaign configs/campaigns/controllers_short.yaml --out runs/campaign-controllers_short`
name: controllers_short
description: hover, paper vs default, mass +-10 %, wind 0 / 3 m/s (reduced robustness)
runner: sim
timeout_s: 600
base:
  scenario: hover
  model_mode: switching
grid:
  controller: [paper, default]
  mass_error: [-0.1, 0.0, 0.1]
  wind_speed_m_s: [0.0, 3.0]
samples:
  count: 1
  seed: 11
  factors:
    seed: {integers: [0, 99999]}
    wind_direction_deg: {uniform: [0.0, 360.0]}
