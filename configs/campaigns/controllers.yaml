# Which controller keeps the paper's bounds where? The paper's switching MPC (paper), this
# project's cascade (default: the paper's with the parts of issue 16 that are switched on) and
# PX4's multicopter PID cascade tuned for this airframe (pid), each flying the hover
# (X -> H -> Y -> T every 15 s, noisy estimate; |e| < 4/4/2 cm, |tau| < 0.1 N m) and the square
# (|tau_x|, |tau_y| < 0.02 N m, every corner), with slow (3 s, the default) and fast (0.5 s)
# formation changes, on the nominal model and with a true airframe 10 % heavier than the
# controller believes: 3 controllers x 2 scenarios x 2 ramps x 2 models x 3 seeds = 72 runs.
# The report pairs the runs that differ only in the controller (each against paper).
# `foldquad campaign configs/campaigns/controllers.yaml --out runs/campaign-controllers`
name: controllers
description: paper vs default vs pid over hover and square, 0.5/3 s formation changes, nominal and +10 % mass
runner: sim
timeout_s: 900
base:
  estimator: truth           # the figures in the docs were flown on the truth (the EKF, the default since issue 17: estimator.yaml)
grid:
  controller: [paper, default, pid]
  scenario: [hover, square]
  ramp_time_s: [0.5, 3.0]
  mass_error: [0.0, 0.1]
  seed: [1, 2, 3]
