# Ground-station interface of the controller process (foldquad-fc): MAVLink links,
# telemetry stream rates, commander behaviour and failsafes. Read by
# firmware_model.mavlink.gcs_link.load_gcs_link_config (links, identity, streams, commands)
# and firmware_model.mission.commander.load_commander_config (commander, failsafe).
# Every timer in this file that faces a ground station counts WALL time.

# PX4's default UDP links, so QGroundControl, MAVProxy, MAVSDK and pymavlink connect with
# no configuration. The vehicle sends from local_port_base + instance to
# remote_host:remote_port_base (+ instance if remote_port_per_instance), and answers
# whoever talks to it on that socket (the last sender's address is remembered).
links:
  bind_host: 127.0.0.1            # loopback by default; 0.0.0.0 to accept other machines
                                  # (foldquad-fc then needs --signing-passphrase-file or --insecure)
  max_peers_per_link: 16          # senders with their own parser per link (least recently heard forgotten)
  gcs:                            # ground stations (QGroundControl, MAVProxy)
    local_port_base: 18570
    remote_host: 127.0.0.1
    remote_port_base: 14550
    remote_port_per_instance: false
  api:                            # APIs / companion scripts (MAVSDK, pymavlink)
    local_port_base: 14580
    remote_host: 127.0.0.1
    remote_port_base: 14540
    remote_port_per_instance: true

identity:
  system_id: 1
  component_id: 1                 # MAV_COMP_ID_AUTOPILOT1 (MAVSDK needs it)

# Telemetry: default rate of each stream in Hz (0 = off until requested). A ground
# station changes them with MAV_CMD_SET_MESSAGE_INTERVAL; MAV_CMD_REQUEST_MESSAGE sends
# one at once. Streams are scheduled on wall time, so a lockstep run at --speed max does
# not flood the socket; no stream may exceed max_stream_rate_hz.
streams:
  heartbeat_hz: 1.0
  sys_status_hz: 1.0
  extended_sys_state_hz: 2.0
  attitude_hz: 20.0
  attitude_quaternion_hz: 10.0
  local_position_ned_hz: 10.0
  global_position_int_hz: 10.0
  vfr_hud_hz: 4.0
  actuator_output_status_hz: 5.0
  mission_current_hz: 1.0
  home_position_hz: 0.5
  gps_global_origin_hz: 0.5       # GPS_GLOBAL_ORIGIN: the local frame's origin (with a GPS-aided EKF once it is set)
  battery_status_hz: 1.0          # BATTERY_STATUS (the SITL's battery, once it has reported)
  estimator_status_hz: 2.0        # ESTIMATOR_STATUS (with --estimator ekf only; docs/estimation.md)
  max_stream_rate_hz: 50.0
  # Cap on datagrams sent per poll and on received datagrams read per poll: a burst
  # (a PARAM_REQUEST_LIST, many STATUSTEXT) is spread over polls instead of overflowing
  # the peer's socket buffer.
  max_sends_per_poll: 64
  max_receives_per_poll: 64
  # Replies waiting to be sent (beyond: dropped, counted as queue_dropped) and PARAM_VALUEs
  # of a PARAM_REQUEST_LIST queued per poll: a flood of requests costs bounded memory.
  max_queue: 256
  param_values_per_poll: 16

commands:
  # A resend (higher confirmation) of a command executed within this time is answered
  # again with the same result instead of being executed twice.
  dedupe_window_s: 5.0
  # Long operations (formation change, DO_SET_ACTUATOR) send COMMAND_ACK IN_PROGRESS with
  # the progress at most this often.
  progress_interval_s: 0.25
  max_dedupe_entries: 256         # commands remembered for retransmission answers
  # PARAM_SETs that rebuild an MPC's QPs are applied between ticks, at most one per this
  # wall time (the latest value of each wins), so a flood never makes a tick late.
  rebuild_min_interval_s: 0.5

# Failsafes (docs/failsafes.md has the table: PX4 equivalent, what happens, the test).
# Each is also a parameter over MAVLink (PX4 name in the comment). Each failsafe event is
# one "failsafe: NAME at t=... s" line on stderr (fc.log) and a STATUSTEXT.
failsafe:
  offboard_loss_timeout_s: 1.0    # COM_OF_LOSS_T: OFFBOARD without setpoints -> hold
  datalink_loss_timeout_s: 10.0   # COM_DL_LOSS_T: no ground-station heartbeat (wall time) -> data link lost
  # NAV_DLL_ACT: 0 off, 1 hold, 2 return, 3 land, 5 terminate, 6 disarm. 2 (return) where
  # PX4 ships 0: this vehicle has no RC link to fall back on, so carrying on would fly until
  # the battery is empty; armed only once a ground-station heartbeat was seen.
  nav_dll_act: 2
  # Geofence, a cylinder about home (0 = that limit off; PX4 ships both 0). GF_ACTION:
  # 0 none, 1 warning, 2 hold, 3 return, 4 terminate, 5 land (PX4 default 2).
  gf_max_hor_dist_m: 100.0        # GF_MAX_HOR_DIST
  gf_max_ver_dist_m: 50.0         # GF_MAX_VER_DIST (height above home)
  gf_action: 2                    # GF_ACTION
  # Battery warning levels (remaining charge, fractions; PX4 defaults) and the action:
  # COM_LOW_BAT_ACT 0 warning, 2 land at critical, 3 return at critical / land at
  # emergency (3 where PX4 ships 0: a vehicle left hovering must not fly to the cut-off).
  bat_low_thr: 0.15               # BAT_LOW_THR
  bat_crit_thr: 0.07              # BAT_CRIT_THR
  bat_emergen_thr: 0.05           # BAT_EMERGEN_THR
  com_low_bat_act: 3              # COM_LOW_BAT_ACT
  sensor_timeout_ms: 200.0        # FQ_SENS_TOUT (no PX4 equivalent): no fresh state estimate -> blind descent, disarm on touchdown
  com_disarm_land_s: 2.0          # COM_DISARM_LAND: disarm this long after landing (0 = off)
  com_disarm_prflt_s: 10.0        # COM_DISARM_PRFLT: disarm this long after arming without a take-off (<= 0 = off)

commander:
  takeoff_altitude_m: 2.0         # MIS_TAKEOFF_ALT: NAV_TAKEOFF with NaN altitude
  max_altitude_m: 50.0            # commands may not ask for more (above home)
  max_speed_m_s: 5.0              # DO_CHANGE_SPEED / DO_REPOSITION limit
  max_transition_time_s: 30.0     # largest formation-change time limit (param2)
  default_acceptance_radius_m: 0.1
  takeoff_speed_m_s: 0.7
  land_speed_m_s: 0.5
  # The landing reference ends this far below the ground so that after touch-down the
  # position MPC keeps the thrust below the weight until the land detector disarms.
  land_target_below_ground_m: 0.3
  rtl_altitude_m: 2.0             # RTL returns at max(current altitude, this)
  landed_altitude_m: 0.1          # land detector: below this altitude above home ...
  landed_speed_m_s: 0.15          # ... and slower than this ...
  landed_time_s: 1.0              # ... for this long = landed (LNDMC_TRIG_TIME; also the ground contact's time)
  # Land detector, ground contact (PX4's MulticopterLandDetector), whatever the estimated altitude
  # (the barometer's drift on GPS): in a landing descent, stopped and with low thrust for landed_time_s.
  landed_z_speed_m_s: 0.25        # LNDMC_Z_VEL_MAX: |vz| below this (must be < land_speed_m_s)
  landed_xy_speed_m_s: 1.5        # LNDMC_XY_VEL_MAX: horizontal speed below this
  landed_rotation_deg_s: 20.0     # LNDMC_ROT_MAX: roll/pitch rate below this, deg/s
  landed_thrust_ratio: 0.85       # FQ_LNDMC_THR: thrust sent below this x hover (the descent's start dips to ~0.97)
  formation_margin_s: 1.0         # a formation change fails this long after its time limit

# Emulated radios on the links (firmware_model/mavlink/impaired_link.py, impairment.py); off
# by default. Per link: one spec for both directions ({loss: 0.1, latency_ms: 50}) or the two
# apart ({to_gcs: {...}, from_gcs: {...}}); keys loss, latency_ms, jitter_ms (uniform ±,
# <= latency_ms), dup, reorder (skips the latency), baud (cap, 10 bits/byte), queue_bytes.
# foldquad-fc --gcs-impairment SPEC replaces every link's spec; --seed seeds the radios. The
# radios count simulation time in lockstep (so a run repeats for a seed), wall time in real time.
impairment:
  # On a capped link the streams are scaled (PX4's rate multiplier) to this share of its data
  # rate (PX4's MAV_x_RATE default is half the serial rate); HEARTBEAT is never scaled.
  telemetry_share: 0.5
  # Telemetry enters a capped radio only while less than this much air time is queued in it:
  # mission, command and parameter replies never wait behind more.
  telemetry_backlog_ms: 50.0
  min_rate_mult: 0.02             # streams slow down on a capped link, never stop
  gcs: {}                         # e.g. {to_gcs: {baud: 57600, loss: 0.05}, from_gcs: {baud: 57600}}
  api: {}
