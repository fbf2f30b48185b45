# The paper's scenario (CF-UAVs-MTST, section 7): 9 UAVs over a 1000 x 1000 m
# region at 10 m and 8 m/s. Until the search planner lands (issue 3) each UAV
# flies the lockstep core's square mission at the paper's altitude and speed.
name: paper
seed: 7
home: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
uavs:
  count: 9
  layout: {kind: grid, spacing_m: 8.0, origin_m: [0.0, 0.0]}
  mavlink_base_port: 14560
timing:
  sync_period_ms: 20
  physics_rate_hz: 500
  mission_rate_hz: 10
  duration_s: 600
mission:
  kind: square
  altitude_m: 10
  speed_m_s: 8
  square_side_m: 100
  hover_s: 2
geofence: {enabled: true, radius_m: 1500, alt_max_m: 120}
targets:
  - motion: random_waypoints
    start_m: [500.0, 500.0]
    speed_m_s: 1.4
    area_m: [[0.0, 0.0], [1000.0, 1000.0]]
