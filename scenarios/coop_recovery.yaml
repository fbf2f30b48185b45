# Issue 6's recovery UAV (paper 5.3: "... or the GCS will activate another recovery UAV"). As
# coop_handover.yaml, but UAV 1 starts with 60 % and UAV 2 has flown its own sweep and landed
# by the time UAV 1's energy runs short (about 220 s): no UAV in the air can take the track, a
# UAV on the ground does not offer by itself, so the handover request expires. The GCS, which
# hears it, activates UAV 2 (landed, with charge): UAV 2 takes off, flies to the target estimate
# (the GCS passes on the newer ones it hears) and takes the track once its own tracker has the
# target; UAV 1 hands over, returns home and lands with charge left.
# A recovery UAV from the ground needs longer than a neighbour in the air, so the reserve is
# 120 s instead of coop_handover's 60 s. The GCS's re-planning is off: it would give UAV 1's
# abandoned sweep to UAV 2 after it lands, and UAV 2 would then be a neighbour in the air.
name: coop_recovery
seed: 31
uavs:
  count: 2
  layout: {kind: line, spacing_m: 6.0, origin_m: [0.0, -10.0]}
  mavlink_base_port: 14990
  battery_initial: [0.60]
timing: {duration_s: 330}
mission: {kind: search, altitude_m: 10, speed_m_s: 6}
search:
  region_m: [[0, 0], [120, 0], [120, 60], [0, 60]]
  plan_band_m: [3.0, 12.0, 8.0]  # where the oblique cascade finds the target (docs/detection.md)
  return_reserve: null
gcs: {replan: false}
network: {backend: netem}
tracking: {enabled: true, cascade: null, search_fps: 5, lost_after_s: 4, standoff_m: 5}
cooperation: {enabled: true, handover_reserve_s: 120, min_helper_endurance_s: 300}
targets:
  - {motion: random_waypoints, start_m: [25.0, 30.0], speed_m_s: 1.3, area_m: [[10.0, 10.0], [50.0, 50.0]]}
scene:
  random_trees: 6
  area_m: [[-20.0, -20.0], [140.0, 80.0]]
  tree_height_m: [4.0, 7.0]
geofence: {enabled: true, radius_m: 500, alt_max_m: 60}
camera: {gimbal_pitch_deg: 30}
