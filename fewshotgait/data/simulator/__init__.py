"""The soft-sensor gait simulator, the default data."""
