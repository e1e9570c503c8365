"""The simulated world: the hybrid plant, its disturbances and initial states, the closed-loop
runner, the saved record, provenance and the parallel map of many flights."""
