# Issue 5's hard case for one UAV: the walking target turns sharply (90 and ~150 degree
# corners), stops now and then, and passes under a broad tree crown that hides it from the
# camera for about 3 s on every lap. The track must coast on its prediction through the
# crown and pick the target up again on the other side (tests/test_tracking_run.py).
name: track_occlusion
seed: 18  # no stand within 1 s before to 6 s after a crown pass (75, 142, 206 s: 3.5 s under the crown each)
uavs:
  count: 1
  layout: {kind: line, spacing_m: 6.0, origin_m: [0.0, -10.0]}
  mavlink_base_port: 14970
timing: {duration_s: 220}
mission: {kind: search, altitude_m: 10, speed_m_s: 6}
search:
  region_m: [[0, 0], [60, 0], [60, 50], [0, 50]]
  plan_band_m: [3.0, 12.0, 8.0]  # where the oblique cascade finds the target (docs/detection.md)
tracking: {enabled: true, cascade: null, search_fps: 5, lost_after_s: 6, standoff_m: 5}
targets:
  # A lap of about 70 m (50 s at 1.4 m/s, plus stops): east along y = 20, north along x = 45,
  # then back south-west to the start. The crown at (32, 20) spans x = 29.5..34.5 of the first leg.
  - motion: stop_and_go
    start_m: [18.0, 20.0]
    waypoints_m: [[45.0, 20.0], [45.0, 36.0], [18.0, 20.0]]
    speed_m_s: 1.4
    walk_s: [12.0, 25.0]
    stand_s: [3.0, 6.0]
scene:
  trees:
    - {position_m: [32.0, 20.0], height_m: 5.0, crown_radius_m: 2.5}
  random_trees: 6
  area_m: [[-20.0, -20.0], [80.0, 70.0]]
  tree_height_m: [4.0, 7.0]
  clear_radius_m: 6.0
geofence: {enabled: true, radius_m: 500, alt_max_m: 60}
# The search camera looks 30 degrees forward: the shipped cascades find the upright figure of an
# oblique view (the tracking view) far better than the figure seen from straight above (docs/detection.md;
# tracking.cascade: null leaves nadir views, during take-off, undetected); the lanes
# are planned for the band where it does find it (search.plan_band_m).
camera: {gimbal_pitch_deg: 30}
