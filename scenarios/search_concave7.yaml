# 7 UAVs search an L-shaped (concave) region of 57 600 m^2 at 10 m: the
# decomposition gives 7 connected, equal-area sub-areas of a polygon that is
# not a grid of rectangles.
name: search_concave7
seed: 5
uavs:
  count: 7
  layout: {kind: line, spacing_m: 6.0, origin_m: [0.0, -10.0]}
  mavlink_base_port: 14760
timing: {duration_s: 400}
mission: {kind: search, altitude_m: 10, speed_m_s: 8}
search:
  region_m: [[0, 0], [300, 0], [300, 120], [120, 120], [120, 300], [0, 300]]
geofence: {enabled: true, radius_m: 600, alt_max_m: 60}
targets:
  - {motion: still, start_m: [60.0, 200.0]}
