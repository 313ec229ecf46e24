"""The run's machinery: configuration, the method registry, the cell runner, executors, records and the run folder."""
