"""Where a dataset comes from (a recordings directory or the simulator) and what it holds."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from fewshotgait.data.recordings import load_recordings
from fewshotgait.data.schema import MODES, PHASES, Dataset
from fewshotgait.errors import FewShotGaitError


def load_data(data_dir: str | Path | None, window: int = 100, simulator_overrides: dict | None = None,
              seed: int = 0) -> Dataset:
    """The recordings in `data_dir`, or the simulator's dataset when it is None."""
    if data_dir is not None:
        return load_recordings(data_dir, min_frames=window)
    from fewshotgait.data.simulator import (  # imported lazily: only the simulator needs it
        SimulatorConfig,
        simulate,
    )

    return simulate(SimulatorConfig(**(simulator_overrides or {})), seed=seed)


def dataset_for(config: dict) -> Dataset:
    """The dataset a resolved configuration names in its [data] section."""
    data = config["data"]
    if data["source"].startswith("memory:"):
        raise FewShotGaitError(f"the run used an in-memory dataset ({data['source']!r}): pass it again (--data DIR"
                               " on the command line, data= in Python)")
    source = None if data["source"] == "simulator" else data["source"]
    return load_data(source, window=data["window"], simulator_overrides=data["simulator"], seed=data["seed"])


def summarize(dataset: Dataset) -> dict:
    """Subjects x modes: trials, seconds and phase shares; plain data for tables and --json."""
    cells: dict[str, dict[str, dict]] = {}
    phase_counts = {mode: np.zeros(len(PHASES), dtype=np.int64) for mode in MODES}
    for trial in dataset.trials:
        cell = cells.setdefault(trial.subject, {}).setdefault(trial.main_mode, {"trials": 0, "seconds": 0.0})
        cell["trials"] += 1
        cell["seconds"] += trial.frames / dataset.fs_hz
        phase_counts[trial.main_mode] += np.bincount(trial.phase, minlength=len(PHASES))
    shares = {mode: dict(zip(PHASES, (counts / counts.sum()).round(4).tolist()))
              for mode, counts in phase_counts.items() if counts.sum()}
    return {
        "name": dataset.name, "fs_hz": dataset.fs_hz, "channels": list(dataset.channels),
        "subjects": len(dataset.subjects), "trials": len(dataset.trials), "frames": dataset.frames,
        "seconds": round(dataset.frames / dataset.fs_hz, 2),
        "by_subject_mode": cells, "phase_share_by_mode": shares,
    }
