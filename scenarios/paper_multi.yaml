# The paper's region and fleet (scenarios/paper.yaml) with several targets (issue 32): three walkers and a car.
# Two of the walkers cross: A walks east-west and B north-south on 60 m legs that meet at (330, 380),
# both there at 30 s and every 60 s after. Every tracker tracks every target in view
# (tracking.multi_target: services/tracker/mtt.py), detecting pedestrians and vehicles (one learned
# detector per kind); each UAV follows its oldest confirmed track. The GCS fuses the UAVs' reports into
# fleet targets (services/gcs/fleet.py) and the run completes once it has found the four
# (search.end: targets_found) or every sweep is flown.
name: paper_multi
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
  duration_s: 3000  # a bound: the run ends once the four targets are found
mission:
  kind: search
  altitude_m: 10
  speed_m_s: 8
# The search camera looks 30 degrees forward: the shipped cascades find the upright figure of an
# oblique view far better than the figure seen from straight above (docs/detection.md).
camera: {hfov_rad: 2.0, width_px: 640, height_px: 480, fps: 30, gimbal_pitch_deg: 30}
search:
  region_m: [[0, 0], [1000, 0], [1000, 1000], [0, 1000]]
  end: targets_found
  expected_targets: 4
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
# third of the frames (docs/results.md). The cascade keys below (band, verifier, stages) apply to `detector: cascade`, the paper's
# baseline (docs/detection.md).
tracking: {enabled: true, detector: learned, cascade: null, search_fps: 3, track_fps: 10, lost_after_s: 4, standoff_m: 5, confirm_min_age_s: 0.3,
           search_range_m: 12, search_ahead_min_m: 3, verifier: services/tracker/data/target_verifier.npz,
           search_stages: 12, search_scale_factor: 1.05, multi_target: true}
cooperation: {enabled: true, handover_reserve_s: 60}
geofence: {enabled: true, radius_m: 1500, alt_max_m: 120}
targets:
  - {motion: waypoints, start_m: [300.0, 380.0], waypoints_m: [[360.0, 380.0], [300.0, 380.0]], speed_m_s: 1.0}
  - {motion: waypoints, start_m: [330.0, 350.0], waypoints_m: [[330.0, 410.0], [330.0, 350.0]], speed_m_s: 1.0,
     shirt_rgb: [0.2, 0.35, 0.8]}
  - {motion: random_waypoints, start_m: [620.0, 640.0], speed_m_s: 1.3, area_m: [[580.0, 600.0], [680.0, 700.0]],
     shirt_rgb: [0.9, 0.8, 0.2]}
  - {motion: waypoints, kind: vehicle, start_m: [150.0, 700.0], speed_m_s: 6.0,
     waypoints_m: [[450.0, 700.0], [450.0, 850.0], [150.0, 850.0], [150.0, 700.0]]}
