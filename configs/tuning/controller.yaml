# The controller that flies, and the presets of the MPC cascade. Read by
# firmware_model.control.controllers.load_controller_selection (docs/control.md).
#
# name: a controller of the registry (firmware_model/control/controllers.py):
#   paper   - the paper's switching MPC cascade exactly (the golden figures);
#   default - the same cascade with the parts of `presets.default` switched on (issue 16).
# --controller NAME on foldquad sim / foldquad run / foldquad-fc, the campaign factor
# `controller` and the MAVLink parameter FQ_CTRL (only while disarmed) override it.
controller:
  name: default

# A preset is data: which parts of the one cascade are on, with which tuning (no fork of the
# code). `paper` is every part off. Each part is its own switch and MAVLink parameter
# (firmware_model/control/mpc_cascade.py CascadeParts; docs/control.md has the equations).
presets:
  default:
    # 1. offset-free position: a Kalman filter on an external acceleration per NED axis
    #    (mav_control_rw's KFDisturbanceObserver) feeding the position MPC's steady-state targets
    position_observer: 1                      # MPC_DOB_EN
    position_observer_noise_m_s2: 0.15        # MPC_DOB_Q, random walk of d, (m/s^2)/sqrt(s); 0.5 was
                                              # noisier: hover |tau| at the 0.1 N m limit, y 13 mm
    position_observer_limit_m_s2: 3.0         # MPC_DOB_LIM, |d| bound per axis
    position_observer_accel_noise_m_s2: 0.2
    position_observer_position_noise_m: 0.002 # the estimate's noise (scenario estimate_noise)
    position_observer_velocity_noise_m_s: 0.005
    airborne_height_m: 0.3                    # the observers learn only this far above the arming height
    observer_mode_reset: 0                    # MPC_DOB_RST: 0 the estimates restart on arming only; 1 on every
                                              # flight-mode change too (a +10 % mass vehicle then sags at each
                                              # change while they learn again: docs/control.md)
    # 2. offset-free attitude: a Kalman filter on an external torque per body axis feeding the
    #    attitude MPC's steady-state input (u_ss = -d)
    torque_observer: 1                        # MPC_TOB_EN
    torque_observer_noise_nm: 0.05            # MPC_TOB_Q, (N m)/sqrt(s)
    torque_observer_limit_nm: 0.08            # MPC_TOB_LIM
    torque_observer_rate_noise_rad_s: 0.005
    torque_observer_alpha_noise_rad_s2: 0.5
    # What each observer hands its MPC: d through a first-order low-pass of max(tau, k L) (L the
    # loop delay, delay_ms plus the buses). Handed over as it is (the filter tracks within 2 ticks,
    # ~20 Hz), d closes a loop around the delay: hover at 50 ms x 52-122 mm, pitch torque chattering
    # at the 0.1 N m limit; with 0.5 s / 1 s / k 20: 8-12 mm (seeds 1-4, docs/control.md)
    torque_observer_time_constant_s: 0.5      # MPC_TOB_TAU
    position_observer_time_constant_s: 0.3    # MPC_DOB_TAU (1 s: +10 % mass, z 35 mm at 8 s, after take-off)
    observer_delay_factor: 20.0               # MPC_OBS_DLYK
    # 3. delay compensation: both MPCs start from the state predicted over the loop delay with
    #    the commands already sent (firmware_model/control/delay_predictor.py). foldquad-fc adds
    #    the --target profile's (or foldquad run's) mean sensor + actuator bus latency to delay_ms;
    #    in plain lockstep the delay is 0 and the prediction the identity.
    delay_compensation: 1                     # MPC_DELAY_EN
    delay_ms: 0.0                             # MPC_DELAY_MS, configured loop delay beyond the buses
    # 4. morphing awareness: the attitude MPC predicts, over its horizon, the torque that the motors'
    #    25 ms lag leaves out of a formation change's thrust redistribution (the arm trajectory is
    #    known when the change is commanded; firmware_model/control/morph_preview.py). On: the hover
    #    at 0.25 s ramps 0.63 m -> 0.011 m of x, 4/4 seeds (configs/campaigns/morphing.yaml, docs/control.md)
    morph_preview: 1                          # MPC_MORPH_EN
    morph_preview_gain: 1.0                   # MPC_MORPH_K, scale of the previewed lag torque
    morph_servo_delay_ms: 100.0               # MPC_MORPH_DLY, the servos start a change this late (the
                                              # MPC meets the lag torque ahead; hover 0.25 s seed 3: 52 -> 9 mm)
    morph_schedule_lead_ms: 0.0               # MPC_MORPH_LEAD, LPV: schedule on the previewed arms
    # 5. what the attitude MPC is handed between position-MPC ticks (docs/control.md): the roll/pitch/yaw
    #    setpoint ramped from the last to the new one over a position period instead of a step every
    #    100 ms, and the body rates through a Kalman filter on the MPC's own torque model instead of
    #    the gyro's 2.4 mrad/s noise as it is. Square on the EKF (mocap), seeds 1-6, max |tau_x|/|tau_y|:
    #    0.0238 / 0.0274 N m -> 0.0106 / 0.0175 (either alone: 0.0106 / 0.0226 and 0.0219 / 0.0272)
    attitude_setpoint_ramp_s: 0.1             # MPC_ATT_RAMP, s (0 = a step at each position-MPC tick)
    rate_filter_noise_rad_s2: 0.05            # MPC_RATE_KF_Q, rad/s^2: the model's unmodelled angular
                                              # acceleration (0 = the rates as measured); gain 0.19
    rate_filter_gyro_noise_rad_s: 0.0024      # MPC_RATE_KF_R, rad/s per tick (the BMI088's at 100 Hz)
    rate_filter_bias_noise_rad_s2_sqrt_s: 0.03  # MPC_RATE_KF_QB, (rad/s^2)/sqrt(s): an angular-acceleration bias
                                              # beside the rate (what the model gets wrong slowly; without it a
                                              # +10 % mass hover drifts x 9.4 -> 13.0 mm in the Y -> T change)
    rate_filter_gate_rad_s: 0.1               # MPC_RATE_KF_GATE, rad/s: an innovation beyond it passes the
                                              # measurement (flights: <= 0.025; a gyro WRONG fault: tens)
