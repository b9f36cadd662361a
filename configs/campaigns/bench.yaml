# The campaign of `foldquad bench campaign` (run once with 1 worker, once with 2):
# 16 in-process hovers of 20 s (X -> T at 10 s), 8 seeds x switching/LPV.
name: bench
description: 16 x 20 s hover (X -> T at 10 s), 8 seeds x switching/LPV, for the scaling benchmark
runner: sim
timeout_s: 300
base:
  scenario: hover
  duration_s: 20.0
  formation_sequence: [T]
  change_times_s: [10.0]
grid:
  seed: [1, 2, 3, 4, 5, 6, 7, 8]
  model_mode: [switching, lpv]
