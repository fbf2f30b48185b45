"""Target tracking cores: detection, ground-plane motion estimation, tracking guidance, metrics."""
