"""UAV agent: autopilot, MAVLink endpoint and mission layer of one vehicle."""
