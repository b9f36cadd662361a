# The smallest useful campaign (the tests use it): 8 short in-process hover flights,
# seeds x wind x model mode, one formation change (X -> T at 10 s, the hardest one).
# `foldquad campaign configs/campaigns/smoke.yaml --out runs/campaign-smoke`
name: smoke
description: 8 short hovers (20 s, X -> T at 10 s); seeds x wind 0/2 m/s x switching/LPV
runner: sim
timeout_s: 300
base:
  scenario: hover
  duration_s: 20.0
  formation_sequence: [T]
  change_times_s: [10.0]
grid:
  seed: [1, 2]
  wind_speed_m_s: [0.0, 2.0]
  model_mode: [switching, lpv]
