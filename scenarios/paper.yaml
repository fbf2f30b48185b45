# The paper's scenario (CF-UAVs-MTST, sections 5-8) with everything on: 9 UAVs sweep a 1000 x 1000 m region
# at 10 m and 8 m/s with the paper's camera (640 x 480, 2.0 rad, 30 frames/s) while a pedestrian
# walks in a park where three sub-areas meet; every UAV carries a tracker, every message goes
# through the network emulator (the paper's 250 m range), the cooperative layer runs. The UAV
# that finds the target tracks it (measured: UAV 5, detected on its first lane); it starts with
# 70 % charge, so after about two minutes of tracking its flight time left before the 20 %
# low-battery failsafe, less the way home, falls under cooperation.handover_reserve_s: it asks
# for a handover, a neighbour in radio range takes the track over, and it returns home and lands
# with charge left. One battery does not last a sweep: the UAVs come home on the energy-aware
# return, get a fresh battery from the ground crew and resume (paper_search.yaml, the search
# alone: every sweep flown at about 1485 s). The run ends once every sweep is flown, or at
# timing.duration_s. The tracking UAVs leave their sweeps for minutes, so the search here ends
# well after 1485 s: the last recorded whole run completed at 2319 s (docs/results.md); 3000 s
# bounds it. Nine cameras make it compute-bound (its wall time on 2 cores: README);
# tests/test_paper_run.py checks its first 450 s, scenarios/paper_search.yaml is the search alone.
name: paper
seed: 7
home: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
uavs:
  count: 9
  layout: {kind: grid, spacing_m: 8.0, origin_m: [0.0, 0.0]}
  mavlink_base_port: 14560
  battery_swap_s: 60  # ground crew at the launch point (the sweeps do not fit one battery)
  battery_initial: [1.0, 1.0, 1.0, 1.0, 0.70]
timing:
  sync_period_ms: 20
  physics_rate_hz: 500
  mission_rate_hz: 10
  duration_s: 3000  # a bound: the run ends once every sweep is flown
mission:
  kind: search
  altitude_m: 10
  speed_m_s: 8
# The search camera looks 30 degrees forward: the shipped cascades find the upright figure of an
# oblique view far better than the figure seen from straight above (docs/detection.md).
camera: {hfov_rad: 2.0, width_px: 640, height_px: 480, fps: 30, gimbal_pitch_deg: 30}
search:
  region_m: [[0, 0], [1000, 0], [1000, 1000], [0, 1000]]
  planner: coverage
  overlap: 0.08
network: {backend: netem}
# At 8 m/s the walking figure stays detectable for well under a second of a pass (measured: UAV 5
# found it in 11 of 14 frames over 0.38 s, 12-9 m ahead, then lost it as the view steepened), so a
# candidate is confirmed from 0.3 s on instead of 0.5 s.
# Without a track the detector looks only within 12 m (the oblique cascade's training band): farther
# out on this open grass it confirmed two false tracks, 13 and 17 m ahead. Within 12 m it still
# confirmed three, on spots of the grass texture; the verifier (a second look at each box's shape and
# colour, services/tracker/verifier.py) rejects all the cascade's false detections on this scene's
# grass in 800 test views and keeps every true one (services/tracker/data/README.md).
# A whole-frame scan covers only the rows of the ground 3-12 m ahead, the oblique cascade's training
# band (search_ahead_min_m): the rows below it are most of the image, and a target crosses the band
# before it comes nearer. Measured on 120 simulated lane passes over this scene
# (benchmarks/bench_search_scan.py, seeds 5 and 6): the band costs 0.35 times the detection CPU of the
# 12 m range scan and finds the target about as often: at least one hit in 60 passes (range: 57), at
# least two, as a track needs, in 43 (range: 45): 30 of 35 passes within 4 m of the lane, 13 of 47 at
# 4-8 m, none of 38 farther (docs/detection.md).
# Whole-frame scans use the oblique cascade's first 12 stages at window scales 1.05 apart
# (search_stages, search_scale_factor): they find the walker in more views than all 15 stages at 1.1
# (verified recall on 800 views of this scene 0.9675 against 0.7375) and fire on more clutter for the
# verifier to reject. The whole run with them on a verifier that had never been shown a UAV
# (2026-12-22) confirmed false tracks on the fleet's own parked UAVs, seen by UAVs climbing out of the
# home grid after their battery swaps; the verifier now has a second stage trained on views of the
# fleet (parked on the home grid, neighbours in the air) with a threshold of its own: of 318 cascade
# detections on airframes in 800 held-out fleet views it keeps none (the verifier without it: 194;
# services/tracker/data/README.md), and the whole run with it (2026-12-23) confirmed no false track.
tracking: {enabled: true, cascade: null, search_fps: 5, lost_after_s: 4, standoff_m: 5, confirm_min_age_s: 0.3,
           search_range_m: 12, search_ahead_min_m: 3, verifier: services/tracker/data/target_verifier.npz,
           search_stages: 12, search_scale_factor: 1.05}
cooperation: {enabled: true, handover_reserve_s: 60}
geofence: {enabled: true, radius_m: 1500, alt_max_m: 120}
targets:
  - motion: random_waypoints
    start_m: [325.0, 360.0]
    speed_m_s: 1.4
    area_m: [[290.0, 330.0], [360.0, 430.0]]
