# The paper's scenario (CF-UAVs-MTST, sections 5-8) with everything on: 9 UAVs sweep a 1000 x 1000 m region
# at 10 m and 8 m/s with the paper's camera (640 x 480, 2.0 rad, 30 frames/s) while a pedestrian
# walks in a park where three sub-areas meet; every UAV carries a tracker, every message goes
# through the network emulator (the paper's 250 m range), the cooperative layer runs. The UAV
# that finds the target tracks it; when its flight time left before the 20 % low-battery
# failsafe, less the way home, falls under cooperation.handover_reserve_s, it asks for a
# handover, a neighbour in radio range takes the track over, and it returns home and lands with
# charge left. UAV 5 starts with 70 % charge for a handover about two minutes into its track: it
# found the walker first with the cascade detector; with the learned one UAV 7 does, at 74 s,
# and hands over at 577 s (docs/results.md; tests/test_paper_run.py's 450 s gives UAV 7 the 70 %). One battery does not last a sweep: the UAVs come home on the energy-aware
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
  # The learned detector's probability of detection per pass against the walker's cross-track
  # offset at this geometry (10 m, 8 m/s, gimbal 30 deg, 3 frames/s) over this scene, as
  # benchmarks/bench_search_scan.py measured it (120 passes, 7-13 a bin; docs/results.md): the
  # evaluator maps it over the flown passes (metrics coverage.detectable.pod). The lanes stay
  # 19.5 m apart; `lane_pod: 0.95` would space them by it (36 m: sweeps of 382 s instead of 697 s).
  pod_curve: [[2, 1.0], [4, 1.0], [6, 1.0], [8, 1.0], [10, 1.0], [12, 1.0], [14, 1.0], [16, 1.0], [18, 1.0],
              [20, 1.0], [22, 0.91], [24, 0.88]]
network: {backend: netem}
# Detection: the learned detector (tracking.detector: learned; services/tracker/data/README.md), in
# every view, at its own threshold (chosen for 0.01 false detections per frame on validation renders).
# Search frames at 3 per second: on 60 simulated lane passes over this scene the walker was
# detected in two frames or more of every pass within half a lane spacing, at 3 as at 5 frames/s
# (benchmarks/bench_search_scan.py; docs/results.md); rendering is most of the run's CPU. A
# candidate is confirmed from 0.3 s on: at 8 m/s the walker stays in view for under a second of a
# pass. A tracking UAV takes 10 frames per second, not the camera's 30: on track_small.yaml the
# track's continuity (0.997) and precision at 20 px (0.997) are the same at 10 as at 30, for a
# third of the frames; through track_occlusion.yaml's crown passes, continuity 0.988 against
# 0.991 (docs/results.md). The cascade keys below (band, verifier, stages) apply to
# `detector: cascade`, the paper's baseline (docs/detection.md).
tracking: {enabled: true, detector: learned, cascade: null, search_fps: 3, track_fps: 10, lost_after_s: 4, standoff_m: 5, confirm_min_age_s: 0.3,
           search_range_m: 12, search_ahead_min_m: 3, verifier: services/tracker/data/target_verifier.npz,
           search_stages: 12, search_scale_factor: 1.05}
cooperation: {enabled: true, handover_reserve_s: 60}
geofence: {enabled: true, radius_m: 1500, alt_max_m: 120}
targets:
  - motion: random_waypoints
    start_m: [325.0, 360.0]
    speed_m_s: 1.4
    area_m: [[290.0, 330.0], [360.0, 430.0]]
