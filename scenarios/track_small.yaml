# One UAV searches a 60 x 50 m field for a walking pedestrian, detects it with the
# shipped cascade, and tracks it from 10 m (issue 5's single-UAV pipeline).
name: track_small
seed: 11
uavs:
  count: 1
  layout: {kind: line, spacing_m: 6.0, origin_m: [0.0, -10.0]}
  mavlink_base_port: 14950
timing: {duration_s: 240}
mission: {kind: search, altitude_m: 10, speed_m_s: 6}
search:
  region_m: [[0, 0], [60, 0], [60, 50], [0, 50]]
  plan_band_m: [3.0, 12.0, 8.0]  # where the oblique cascade finds the target (docs/detection.md)
tracking: {enabled: true, cascade: null, search_fps: 5, lost_after_s: 3, standoff_m: 5}
targets:
  - {motion: random_waypoints, start_m: [35.0, 28.0], speed_m_s: 1.4, area_m: [[10.0, 10.0], [60.0, 45.0]]}
scene:
  random_trees: 8
  area_m: [[-20.0, -20.0], [120.0, 100.0]]
  tree_height_m: [4.0, 7.0]
  random_buildings: 2
  building_height_m: [3.0, 6.0]
geofence: {enabled: true, radius_m: 500, alt_max_m: 60}
# The search camera looks 30 degrees forward: the shipped cascades find the upright figure of an
# oblique view (the tracking view) far better than the figure seen from straight above (docs/detection.md;
# tracking.cascade: null leaves nadir views, during take-off, undetected); the lanes
# are planned for the band where it does find it (search.plan_band_m).
camera: {gimbal_pitch_deg: 30}
