"""The simulated world: the hybrid plant, its disturbances and initial states, the closed-loop
runner, the saved record and its provenance."""
