# Post-change error at fast (0.5 s) formation changes, paper against default, paired over seeds
# (issue 16 target: default >= 30 % less). The hover, every change ramped over 0.5 s, 4 seeds:
# 2 controllers x 4 = 8 runs (reduced for a shared 2-core machine; add seeds for a tighter interval).
# `foldquad campaign configs/campaigns/fast_changes.yaml --out runs/campaign-fast_changes`
name: fast_changes
description: hover with 0.5 s formation changes, paper vs default, 4 seeds (paired)
runner: sim
timeout_s: 900
base:
  estimator: truth           # the figures in the docs were flown on the truth (the EKF, the default since issue 17: estimator.yaml)
  scenario: hover
  model_mode: switching
  ramp_time_s: 0.5
grid:
  controller: [paper, default]
  seed: [1, 2, 3, 4]
