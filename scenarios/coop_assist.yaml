# Issue 6's assist request: the walking target goes into a building (10 x 10 m, 4 m tall; the
# kinematic target walks through it, in at one door and out at the other) and stays hidden
# for about 7 s, longer than tracking.lost_after_s. The tracking UAV asks its neighbour for
# help over the radio (through the network emulator); the neighbour offers, is assigned and
# searches around the prediction; whoever sees the target again closes the request.
name: coop_assist
seed: 41
uavs:
  count: 2
  layout: {kind: line, spacing_m: 6.0, origin_m: [0.0, -10.0]}
  mavlink_base_port: 15010
timing: {duration_s: 200}
mission: {kind: search, altitude_m: 10, speed_m_s: 6}
search:
  region_m: [[0, 0], [120, 0], [120, 60], [0, 60]]
  plan_band_m: [3.0, 12.0, 8.0]  # where the oblique cascade finds the target (docs/detection.md)
network: {backend: netem}
tracking: {enabled: true, cascade: null, search_fps: 5, lost_after_s: 4, standoff_m: 5}
cooperation: {enabled: true}
targets:
  # A lap of 150 m (about 107 s at 1.4 m/s): east along y = 30 through the building at
  # x = 45..55, north, west along y = 45, south.
  - motion: waypoints
    start_m: [20.0, 30.0]
    waypoints_m: [[80.0, 30.0], [80.0, 45.0], [20.0, 45.0], [20.0, 30.0]]
    speed_m_s: 1.4
scene:
  buildings:
    - {position_m: [50.0, 30.0], size_m: [10.0, 10.0, 4.0]}
  random_trees: 6
  area_m: [[-20.0, -20.0], [140.0, 80.0]]
  tree_height_m: [4.0, 7.0]
  clear_radius_m: 6.0
geofence: {enabled: true, radius_m: 500, alt_max_m: 60}
# The search camera looks 30 degrees forward (docs/detection.md).
camera: {gimbal_pitch_deg: 30}
