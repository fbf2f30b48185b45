# Several targets, one UAV (issue 32): the UAV of track_small.yaml searches a 60 x 50 m field where two
# walkers cross at (32, 25) (both there at 14 s, and every 28 s after) and a third stands at (12, 40);
# its tracker tracks every target in view (tracking.multi_target: services/tracker/mtt.py) and follows
# the oldest confirmed track. tests/test_multi_target_run.py checks it.
name: track_multi_small
seed: 11
uavs:
  count: 1
  layout: {kind: line, spacing_m: 6.0, origin_m: [0.0, -10.0]}
  mavlink_base_port: 14950
timing: {duration_s: 90}
barrier: {startup_timeout_s: 600}  # the tracker loads its models slowly on a loaded machine
mission: {kind: search, altitude_m: 10, speed_m_s: 6}
search:
  region_m: [[0, 0], [60, 0], [60, 50], [0, 50]]
  plan_band_m: [3.0, 12.0, 8.0]
tracking: {enabled: true, cascade: null, search_fps: 5, track_fps: 10, lost_after_s: 3, standoff_m: 5,
           multi_target: true}
targets:
  - {motion: waypoints, start_m: [18.0, 25.0], waypoints_m: [[46.0, 25.0], [18.0, 25.0]], speed_m_s: 1.0}
  - {motion: waypoints, start_m: [32.0, 11.0], waypoints_m: [[32.0, 39.0], [32.0, 11.0]], speed_m_s: 1.0,
     shirt_rgb: [0.2, 0.35, 0.8]}
  - {motion: still, start_m: [12.0, 40.0], shirt_rgb: [0.9, 0.8, 0.2]}
scene:
  random_trees: 4
  area_m: [[-20.0, -20.0], [120.0, 100.0]]
  tree_height_m: [4.0, 7.0]
geofence: {enabled: true, radius_m: 500, alt_max_m: 60}
camera: {gimbal_pitch_deg: 30}
