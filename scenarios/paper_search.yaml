# The paper's search alone (CF-UAVs-MTST, sections 6.1 and 7; scenarios/paper.yaml is the whole
# scenario, with tracking, the radio and cooperation, and costs far more wall time; here the
# sweeps, the energy-aware returns, battery swaps and resumed sweeps end at about 1485 s of
# simulated time, docs/results.md): 9 UAVs sweep a
# 1000 x 1000 m region at 10 m and 8 m/s with the default camera (640 x 480,
# 2.0 rad horizontal field of view, 30 frames/s) pointing straight down. The GCS
# splits the region into 9 sub-areas, plans a lawnmower for each from the camera
# footprint, uploads the missions over MAVLink and starts the search; the world
# measures coverage from the flown trajectories (metrics.json `coverage`,
# coverage.png). search.planner: paper reproduces the paper's own pattern.
name: paper_search
seed: 7
home: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
uavs:
  count: 9
  layout: {kind: grid, spacing_m: 8.0, origin_m: [0.0, 0.0]}
  mavlink_base_port: 14560
  battery_swap_s: 60  # ground crew at the launch point (the sweeps do not fit one battery)
timing:
  sync_period_ms: 20
  physics_rate_hz: 500
  mission_rate_hz: 10
  duration_s: 1500
mission:
  kind: search
  altitude_m: 10
  speed_m_s: 8
camera: {hfov_rad: 2.0, width_px: 640, height_px: 480, fps: 30, gimbal_pitch_deg: 0}
search:
  region_m: [[0, 0], [1000, 0], [1000, 1000], [0, 1000]]
  planner: coverage
  overlap: 0.08
geofence: {enabled: true, radius_m: 1500, alt_max_m: 120}
targets:
  - motion: random_waypoints
    start_m: [500.0, 500.0]
    speed_m_s: 1.4
    area_m: [[0.0, 0.0], [1000.0, 1000.0]]
