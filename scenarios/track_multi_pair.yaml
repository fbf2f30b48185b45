# Several targets, two UAVs (issue 32): the fleet acts on its assignment. A 120 x 50 m field split
# between two UAVs (east-west lanes: UAV 1 sweeps x < 60 m, UAV 2 x > 60 m); two walkers cross at
# (95, 8) at 20 s, by UAV 2's first lane and far beyond the reach of UAV 1's camera (about 12 m). UAV 2's
# tracker finds both and reports them; the GCS keeps the first for UAV 2 and dispatches UAV 1, still
# searching, to the other (a FleetOrder through the emulated radio), which flies there until its own
# tracker has it. tests/test_multi_target_run.py checks it.
name: track_multi_pair
seed: 11
uavs:
  count: 2
  layout: {kind: line, spacing_m: 6.0, origin_m: [0.0, -10.0]}
  mavlink_base_port: 14960
timing: {duration_s: 60}
barrier: {startup_timeout_s: 600}  # two trackers load their models slowly on a loaded machine
mission: {kind: search, altitude_m: 10, speed_m_s: 6}
network: {backend: netem}
search:
  region_m: [[0, 0], [120, 0], [120, 50], [0, 50]]
  plan_band_m: [3.0, 12.0, 8.0]
tracking: {enabled: true, cascade: null, search_fps: 5, track_fps: 10, lost_after_s: 3, standoff_m: 5,
           multi_target: true}
targets:
  - {motion: waypoints, start_m: [75.0, 8.0], waypoints_m: [[115.0, 8.0], [75.0, 8.0]], speed_m_s: 1.0}
  - {motion: waypoints, start_m: [95.0, 28.0], waypoints_m: [[95.0, 0.0], [95.0, 28.0]], speed_m_s: 1.0,
     shirt_rgb: [0.2, 0.35, 0.8]}
scene:
  random_trees: 4
  area_m: [[-20.0, -20.0], [140.0, 100.0]]
  tree_height_m: [4.0, 7.0]
geofence: {enabled: true, radius_m: 500, alt_max_m: 60}
camera: {gimbal_pitch_deg: 30}
