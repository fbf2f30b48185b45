# A small search for tests and quick looks: 2 UAVs sweep a 120 x 80 m field at 10 m.
name: search_small
seed: 3
uavs:
  count: 2
  layout: {kind: line, spacing_m: 6.0, origin_m: [0.0, -10.0]}
  mavlink_base_port: 14700
timing: {duration_s: 200}
mission: {kind: search, altitude_m: 10, speed_m_s: 8}
search:
  region_m: [[0, 0], [120, 0], [120, 80], [0, 80]]
geofence: {enabled: true, radius_m: 500, alt_max_m: 60}
targets:
  - {motion: still, start_m: [60.0, 40.0]}
