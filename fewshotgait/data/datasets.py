"""Where a dataset comes from, as a registry of data sources, and what a dataset holds.

A configuration's `data.source` names its source: "simulator" (the default data), a recordings
directory (docs/RECORDINGS.md), or "memory:<name>" (a Dataset the Python API was handed). Each source
is one `DataSource` entry: what `data.source` values it serves and how it loads them. A new source (a
public dataset's own layout, say) is one `register_source` call and its test; `fewshotgait data
sources` lists them (docs/DEVELOPMENT.md, "Adding a data source").
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fewshotgait.data.recordings import load_recordings
from fewshotgait.data.schema import MODES, PHASES, Dataset
from fewshotgait.errors import FewShotGaitError


@dataclass(frozen=True)
class DataSource:
    """One kind of data: `serves(source)` says whether a data.source value names it; `load(data)`
    reads it, `data` being the configuration's [data] section (source, window, seed, simulator)."""

    name: str
    description: str
    serves: Callable[[str], bool]
    load: Callable[[object], Dataset]


SOURCES: dict[str, DataSource] = {}


CATCH_ALL = "recordings"  # serves any data.source the others do not: a recordings directory


def register_source(source: DataSource) -> DataSource:
    """Add a data source, before the catch-all recordings entry; the first that serves a data.source
    value loads it."""
    entries = [e for name, e in SOURCES.items() if name not in (source.name, CATCH_ALL)]
    entries += [source] + ([SOURCES[CATCH_ALL]] if CATCH_ALL in SOURCES and source.name != CATCH_ALL else [])
    SOURCES.clear()
    SOURCES.update((e.name, e) for e in entries)
    return source


def source_of(source: str) -> DataSource:
    for entry in SOURCES.values():
        if entry.serves(source):
            return entry
    raise FewShotGaitError(f"data.source {source!r}: no data source serves it (known: {', '.join(SOURCES)})")


def _simulated(data) -> Dataset:
    from fewshotgait.data.simulator import simulate  # imported lazily: only the simulator needs it

    return simulate(data.simulator, seed=data.seed)


def _in_memory(data) -> Dataset:
    raise FewShotGaitError(f"the run used an in-memory dataset ({data.source!r}): pass it again (--data DIR"
                           " on the command line, data= in Python)")


register_source(DataSource("simulator", "the soft-sensor gait simulator (docs/SIMULATOR.md), [data.simulator]",
                           lambda source: source == "simulator", _simulated))
register_source(DataSource("memory", "a Dataset handed to the Python API (memory:<name>); not reloadable",
                           lambda source: source.startswith("memory:"), _in_memory))
register_source(DataSource("recordings", "a recordings directory in the file contract (docs/RECORDINGS.md)",
                           lambda source: True, lambda data: load_recordings(data.source, min_frames=data.window)))


def dataset_for(data) -> Dataset:
    """The dataset of a configuration's [data] section (or of a configuration: its .data)."""
    data = getattr(data, "data", data)
    return source_of(data.source).load(data)


def load_data(data_dir: str | Path | None, window: int = 100, simulator=None, seed: int = 0) -> Dataset:
    """The recordings in `data_dir`, or the simulator's dataset (a SimulatorConfig, or a dict of its
    fields) when it is None."""
    if data_dir is not None:
        return load_recordings(data_dir, min_frames=window)
    from fewshotgait.data.simulator import SimulatorConfig, simulate

    config = simulator if isinstance(simulator, SimulatorConfig) else SimulatorConfig(**(simulator or {}))
    return simulate(config, seed=seed)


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
