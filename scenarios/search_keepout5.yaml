# 5 UAVs search a U-shaped (concave) region with three keep-outs, the no-fly zones of issue 28:
# a 40 x 40 m hole in the left arm, one 8 m from the southern border under the notch, and one
# 10 m from the notch in the right arm. The planner routes lanes, turns and transits round them
# (search.keep_out_clearance_m away) and inside the region (stay_inside: the UAVs start in its
# south-west corner, and nothing crosses the notch); the GCS uploads the keep-outs as exclusion
# fences and the region as an inclusion fence, and the autopilots fly every leg round them.
# metrics.json coverage.keep_out has what was flown inside a keep-out or outside the region (0 m).
name: search_keepout5
seed: 28
uavs:
  count: 5
  layout: {kind: line, spacing_m: 6.0, origin_m: [6.0, 6.0]}
  mavlink_base_port: 14800
timing: {duration_s: 400}
mission: {kind: search, altitude_m: 10, speed_m_s: 8}
search:
  region_m: [[0, 0], [300, 0], [300, 240], [200, 240], [200, 80], [100, 80], [100, 240], [0, 240]]
  keep_out_m:
    - [[20, 150], [60, 150], [60, 190], [20, 190]]
    - [[130, 8], [170, 8], [170, 30], [130, 30]]
    - [[210, 120], [235, 120], [235, 150], [210, 150]]
  keep_out_clearance_m: 5.0
  stay_inside: true
geofence: {enabled: true, radius_m: 600, alt_max_m: 60}
targets:
  - {motion: still, start_m: [250.0, 200.0]}
