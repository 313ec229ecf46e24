"""Recordings, the simulator, windows and tasks: everything before a model is trained."""
