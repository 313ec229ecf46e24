"""The soft-sensor gait simulator, the default data: a stand-in for the paper's private recordings
(docs/SIMULATOR.md: what it models, every parameter with its source, and its calibration).

``simulate(config, seed)`` gives a ``schema.Dataset``; ``simulate_with_truth`` also the ground truth a
recording would not have. The modules, in the order a dataset is built:

- config: ``SimulatorConfig`` (every knob; the defaults are the "calibrated" preset) and the presets
  (``preset_values``, ``apply_preset``).
- protocol: the four channels, the trials of one subject (``protocol``), each trial's plan and the
  recording order.
- population: each subject's drawn parameters and each day's re-donning of the garment.
- gait: strides and gait events, and the joint angles (reference curves from kinematics,
  personalised and time-warped per stride).
- sensor: angle -> strain -> capacitance, with hysteresis (``play_operators``), drift, noise and the
  artefacts (slips, spikes, dropouts, cable motion).
- trial: one trial's stages in order, and ``simulate`` / ``simulate_with_truth`` over the protocol.
- kinematics: the population reference curves and timing (no randomness); streams: how every
  random quantity gets its own keyed stream.
"""
from fewshotgait.data.simulator.config import (
    PRESETS,
    SimulatorConfig,
    apply_preset,
    preset_values,
)
from fewshotgait.data.simulator.protocol import CHANNELS, TrialSpec, protocol, stair_incline_deg
from fewshotgait.data.simulator.sensor import play_operators
from fewshotgait.data.simulator.trial import (
    DATASET_NAME,
    SimulationTruth,
    TrialTruth,
    simulate,
    simulate_with_truth,
)

__all__ = [
    "CHANNELS", "DATASET_NAME", "PRESETS", "SimulationTruth", "SimulatorConfig", "TrialSpec",
    "TrialTruth", "apply_preset", "play_operators", "preset_values", "protocol", "simulate",
    "simulate_with_truth", "stair_incline_deg",
]
