"""World server: MuJoCo physics, the simulation clock and the time barrier."""
