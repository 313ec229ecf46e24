"""Benchmarks of the engine and the suites, with the naive references they are measured against."""
