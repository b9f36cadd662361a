"""PX4's multicopter cascade as the PID baseline (``controller: pid``).

One module per loop, each a pure law plus a small state class, as PX4's own libraries:
``position.py`` (mc_pos_control: position P → velocity PID → acceleration → thrust + tilt),
``attitude.py`` (mc_att_control: quaternion attitude P), ``rate.py`` (mc_rate_control: body-rate
PID, D on the measurement, integrator limit), ``tuning.py`` (the gains, with PX4's parameter
names, and the normalised-torque scaling), ``cascade.py`` (the three wired at the controller
tick: estimate + reference + arm state in, collective thrust + torque out).
"""
