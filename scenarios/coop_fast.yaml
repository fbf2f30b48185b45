# Issue 6's fast target, the paper's stated limitation: a runner at 5 m/s, faster than the
# UAVs' 4 m/s (cruise and tracking). Three UAVs search a 360 x 40 m strip (one 120 m sector
# each). The target waits at the west end, on UAV 1's first lane, until UAV 1 has it, then
# runs east along the strip and back. No UAV can keep up: the tracking UAV, seeing its target
# outrun it, asks for a hand-along ('outrun' request over the radio, through the network
# emulator); a UAV ahead on the target's path offers, comes back along the path, and runs with
# the target as it comes by until its own tracker has it; the UAV left behind goes back to its
# search. The ends of the strip are more than the radio range (250 m) apart; the GCS stands in
# the middle, in range of everyone, and relays. Reported: hand-alongs with their gaps, and the
# fleet's continuity (time with the target in view).
name: coop_fast
seed: 51
uavs:
  count: 3
  layout: {kind: line, spacing_m: 120.0, origin_m: [10.0, -8.0]}
  mavlink_base_port: 15030
timing: {duration_s: 230}
mission: {kind: search, altitude_m: 10, speed_m_s: 4}
search:
  region_m: [[0, 0], [360, 0], [360, 40], [0, 40]]
  plan_band_m: [3.0, 12.0, 8.0]  # where the oblique cascade finds the target (docs/detection.md)
network: {backend: netem}
gcs: {position_m: [180.0, 20.0, 2.0]}
tracking: {enabled: true, cascade: null, search_fps: 5, lost_after_s: 4, standoff_m: 5, max_speed_m_s: 4}
cooperation: {enabled: true, target_max_speed_m_s: 8}
targets:
  - motion: waypoints
    start_m: [35.0, 6.0]
    start_s: 32
    waypoints_m: [[345.0, 6.0], [35.0, 6.0]]
    speed_m_s: 5.0
scene:
  random_trees: 8
  area_m: [[-20.0, -20.0], [380.0, 60.0]]
  tree_height_m: [4.0, 7.0]
  clear_radius_m: 6.0
geofence: {enabled: true, radius_m: 500, alt_max_m: 60}
# The search camera looks 30 degrees forward (docs/detection.md).
camera: {gimbal_pitch_deg: 30}
