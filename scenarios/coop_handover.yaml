# Issue 6's handover: UAV 1 starts with 36 % charge. It finds the walking target and tracks it;
# when its flight time left before the 20 % low-battery failsafe, less the way home, drops under
# cooperation.handover_reserve_s it
# asks for a handover over the radio (through the network emulator); UAV 2 (full battery)
# offers, is assigned, flies to the target estimate and takes the track once its own tracker
# has the target; UAV 1 returns home and lands with charge left.
# The search's energy-aware return (search.return_reserve) is off here: it would rightly send
# UAV 1 home at 58 s with 30 % left (measured), before it finds the target (first detection at
# 65 s); this scenario forces the part-charged UAV into the chase to test the handover.
name: coop_handover
seed: 31
uavs:
  count: 2
  layout: {kind: line, spacing_m: 6.0, origin_m: [0.0, -10.0]}
  mavlink_base_port: 14990
  battery_initial: [0.36]
timing: {duration_s: 200}
mission: {kind: search, altitude_m: 10, speed_m_s: 6}
search:
  region_m: [[0, 0], [120, 0], [120, 60], [0, 60]]
  plan_band_m: [3.0, 12.0, 8.0]  # where the oblique cascade finds the target (docs/detection.md)
  return_reserve: null
network: {backend: netem}
tracking: {enabled: true, cascade: null, search_fps: 5, lost_after_s: 4, standoff_m: 5}
cooperation: {enabled: true, handover_reserve_s: 60, min_helper_endurance_s: 300}
targets:
  - {motion: random_waypoints, start_m: [25.0, 30.0], speed_m_s: 1.3, area_m: [[10.0, 10.0], [50.0, 50.0]]}
scene:
  random_trees: 6
  area_m: [[-20.0, -20.0], [140.0, 80.0]]
  tree_height_m: [4.0, 7.0]
geofence: {enabled: true, radius_m: 500, alt_max_m: 60}
# The search camera looks 30 degrees forward: the shipped cascades find the upright figure of an
# oblique view (the tracking view) far better than the figure seen from straight above (docs/detection.md;
# tracking.cascade: null leaves nadir views, during take-off, undetected); the lanes
# are planned for the band where it does find it (search.plan_band_m).
camera: {gimbal_pitch_deg: 30}
