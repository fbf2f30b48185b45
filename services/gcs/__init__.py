"""Ground control station: area decomposition and coverage path planning (pure cores)."""
