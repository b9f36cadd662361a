# Vehicle-side mission settings, read by foldquad.gcs.mission_files.load_mission_settings().
#
# home: the NED origin of the controller and the planned home of the example missions
# (square_4m.*, hover_formations.*). It is PX4 SITL's default home (Zurich), so
# QGroundControl shows the missions where a PX4 user expects them. Positions in the
# examples are GLOBAL_RELATIVE_ALT about this home; moving home moves the missions.
home:
  latitude_deg: 47.397742
  longitude_deg: 8.545594
  altitude_amsl_m: 488.0

# limits: an upload that breaks one is refused with the matching MAV_MISSION_RESULT
# (NO_SPACE, or INVALID_PARAMn naming the offending parameter).
limits:
  max_items: 500                  # more items -> MAV_MISSION_NO_SPACE
  max_altitude_m: 50.0            # target altitude above home
  min_altitude_m: 0.0             # waypoints / loiters may not go below home level
  max_distance_from_home_m: 500.0 # horizontal distance of any target from home
  max_speed_m_s: 5.0              # largest DO_CHANGE_SPEED

# protocol: vehicle-side timing of the MAVLink mission protocol (wall-clock seconds).
protocol:
  item_timeout_s: 0.25       # re-request a missing item after this long (MAVLink default)
  max_retries: 5             # then give up: 6 x 0.25 s = 1.5 s of silence
  download_timeout_s: 3.0    # a download with no request for this long is over
  ack_repeat_window_s: 15.0  # repeat the final MISSION_ACK if the GCS repeats its last item this long
                             # after (a lost ACK: foldquad-gcs retries 5 x 1.5 s, QGroundControl 5 x 1.5 s)
