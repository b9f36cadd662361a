# How the onboard EKF changes the paper's hover (docs/estimation.md): truth (the SITL's truth +
# the scenario's estimate noise) against the EKF on motion capture and on GPS, 2 seeds, the
# full 65 s hover (X -> H -> Y -> T). The truth rows ignore `aiding` (kept to fill the grid).
name: estimator
description: hover on truth vs the EKF (mocap, GPS), 2 seeds
runner: sim
timeout_s: 900
base:
  scenario: hover
  controller: paper          # the controller of the figures in docs/estimation.md
grid:
  seed: [1, 2]
  estimator: [truth, ekf]
  aiding: [mocap, gps]
