# Lockstep smoke scenario: 9 UAVs take off to 10 m, hold, fly a 40 m square
# (holding at each corner), land where they started.
name: hover
seed: 1
uavs:
  count: 9
  layout: {kind: grid, spacing_m: 6.0, origin_m: [0.0, 0.0]}
  mavlink_base_port: 14560
timing:
  sync_period_ms: 20      # 50 Hz barrier and autopilot
  physics_rate_hz: 500    # 10 physics steps per tick
  mission_rate_hz: 10     # mission layer <-> autopilot MAVLink exchange
  duration_s: 240
barrier:
  deadline_s: 10
  on_participant_loss: end
mission:
  kind: square
  altitude_m: 10
  speed_m_s: 5
  square_side_m: 40
  hover_s: 5
wind:
  gust_std_m_s: 0.3
targets:
  - motion: random_waypoints
    start_m: [30.0, 30.0]
    speed_m_s: 1.4
    area_m: [[-50.0, -50.0], [100.0, 100.0]]
