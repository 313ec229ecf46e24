"""Multi-stage jobs built on the harness and the report: run, reproduce, export, the simulator fit."""
