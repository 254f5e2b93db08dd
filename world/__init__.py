"""The world side of formation-lab: scenarios, dynamics, the reference simulator, metrics."""
