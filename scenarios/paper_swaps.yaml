# The paper scenario (scenarios/paper.yaml, everything on) with every UAV starting on a near-empty
# battery (28-32 %): each flies home on the energy-aware return within its first minute, gets a fresh
# battery (60 s) and climbs out of the home grid again past neighbours parked on their pads, the view
# in which earlier whole paper runs confirmed false tracks on parked UAVs (docs/detection.md). The
# recorded run of this scenario is in docs/results.md.
name: paper_swaps
seed: 7
home:
  lat_deg: 47.397742
  lon_deg: 8.545594
  alt_m: 488.0
uavs:
  count: 9
  layout:
    kind: grid
    spacing_m: 8.0
    origin_m:
    - 0.0
    - 0.0
  mavlink_base_port: 14560
  battery_swap_s: 60
  battery_initial:
  - 0.28
  - 0.29
  - 0.3
  - 0.31
  - 0.32
  - 0.28
  - 0.29
  - 0.3
  - 0.31
timing:
  sync_period_ms: 20
  physics_rate_hz: 500
  mission_rate_hz: 10
  duration_s: 240
mission:
  kind: search
  altitude_m: 10
  speed_m_s: 8
camera:
  hfov_rad: 2.0
  width_px: 640
  height_px: 480
  fps: 30
  gimbal_pitch_deg: 30
search:
  region_m:
  - - 0
    - 0
  - - 1000
    - 0
  - - 1000
    - 1000
  - - 0
    - 1000
  planner: coverage
  overlap: 0.08
network:
  backend: netem
tracking:
  enabled: true
  cascade: null
  search_fps: 5
  lost_after_s: 4
  standoff_m: 5
  confirm_min_age_s: 0.3
  search_range_m: 12
  search_ahead_min_m: 3
  verifier: services/tracker/data/target_verifier.npz
  search_stages: 12
  search_scale_factor: 1.05
cooperation:
  enabled: true
  handover_reserve_s: 60
geofence:
  enabled: true
  radius_m: 1500
  alt_max_m: 120
targets:
- motion: random_waypoints
  start_m:
  - 325.0
  - 360.0
  speed_m_s: 1.4
  area_m:
  - - 290.0
    - 330.0
  - - 360.0
    - 430.0
