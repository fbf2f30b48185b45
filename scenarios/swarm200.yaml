# Swarm scale (issue 31): 200 UAVs search a 2000 x 1500 m region at 30 m and 10 m/s with the
# radio on (the network emulator, 802.11b, 250 m range; the GCS's antenna in the middle of the
# region, so a UAV at the far corners is out of its range) and no cameras (tracking off). The GCS
# splits the region into 200 sub-areas, uploads each UAV's lawnmower over MAVLink through the
# emulated radio and starts the search. On 2 cores the launcher groups the agents (one process
# per core). docs/scale.md has its real-time factor and memory.
name: swarm200
seed: 31
uavs:
  count: 200
  layout: {kind: grid, spacing_m: 8.0, origin_m: [940.0, 690.0]}
  mavlink_base_port: 18000
timing:
  sync_period_ms: 20
  physics_rate_hz: 500
  mission_rate_hz: 10
  duration_s: 240
mission:
  kind: search
  altitude_m: 30
  speed_m_s: 10
search:
  region_m: [[0, 0], [2000, 0], [2000, 1500], [0, 1500]]
gcs:
  position_m: [1000.0, 750.0, 2.0]
network:
  backend: netem
geofence: {enabled: true, radius_m: 2000, alt_max_m: 120}
targets:
  - motion: random_waypoints
    start_m: [1000.0, 750.0]
    speed_m_s: 1.4
    area_m: [[0.0, 0.0], [2000.0, 1500.0]]
