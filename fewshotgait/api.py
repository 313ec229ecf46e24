"""The Python API (`docs/PYTHON_API.md`): datasets, runs and their results as plain data.

    import fewshotgait
    data = fewshotgait.simulate(subjects=4, seed=0)           # or fewshotgait.load_recordings(DIR)
    run = fewshotgait.run_suite("quick", data=data, out="results/nb", overrides={"run.repeats": 1})
    records = fewshotgait.load_run("results/nb")              # a pyarrow Table (.to_pandas() with pandas)
    tables = fewshotgait.summary(run)                         # every table, as pyarrow Tables

The command line is a thin layer over these; fewshotgait.workflows.run keeps the lower-level
run_config(config, registry, out, ...) that they build on.
"""
from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from pathlib import Path

import pyarrow as pa

from fewshotgait.data.schema import Dataset
from fewshotgait.errors import ConfigError


# ---------------------------------------------------------------------------------------- data
def simulate(subjects: int = 9, treadmill_seconds: float = 120.0, seed: int = 0, **settings) -> Dataset:
    """The simulator's dataset (`docs/SIMULATOR.md`); `settings` are SimulatorConfig fields,
    e.g. stair_trials=2 (an unknown one is refused with the list of known ones)."""
    import dataclasses

    from fewshotgait.data.simulator import SimulatorConfig
    from fewshotgait.data.simulator import simulate as simulate_config

    known = {f.name for f in dataclasses.fields(SimulatorConfig)}
    unknown = sorted(set(settings) - known)
    if unknown:
        raise ConfigError(f"simulate: unknown simulator setting {unknown[0]!r} (known: {', '.join(sorted(known))})")
    return simulate_config(SimulatorConfig(subjects=subjects, treadmill_seconds=treadmill_seconds, **settings),
                           seed=seed)


def load_recordings(directory: str | Path, window: int = 100) -> Dataset:
    """A recordings directory (`docs/RECORDINGS.md`), checked; `window` is the
    shortest acceptable trial, in frames."""
    from fewshotgait.data.recordings import load_recordings as load

    return load(directory, min_frames=window)


# ---------------------------------------------------------------------------------------- runs
def _toml_value(value) -> str:
    # JSON spells numbers, booleans, strings and lists the way TOML reads them.
    if isinstance(value, tuple):
        value = list(value)
    return json.dumps(value)


def override_strings(overrides: Mapping | Iterable[str] | None) -> list[str]:
    """{"maml.meta_epochs": 2, "grid": {"steps": [0, 1]}} (or ["maml.meta_epochs=2", ...]) as
    --set strings."""
    if overrides is None:
        return []
    if not isinstance(overrides, Mapping):
        return [str(o) for o in overrides]
    out = []

    def walk(prefix: str, value):
        if isinstance(value, Mapping):
            for key, inner in value.items():
                walk(f"{prefix}.{key}" if prefix else str(key), inner)
        else:
            out.append(f"{prefix}={_toml_value(value)}")

    walk("", overrides)
    return out


def __getattr__(name: str):
    # The run handle is the reports' own (fewshotgait.report.run.Run), imported when first used so that
    # importing the API stays light.
    if name == "Run":
        from fewshotgait.report.run import Run

        return Run
    raise AttributeError(f"module 'fewshotgait.api' has no attribute {name!r}")


def run_suite(suite: str = "quick", data: Dataset | str | Path | None = None, out: str | Path | None = None,
              overrides: Mapping | Iterable[str] | None = None, seed: int | None = None, force: bool = False,
              executor: str = "auto", workers: int | None = None, address: str | None = None,
              tuned_dir: str | Path | None = None, progress: bool = True, write: bool = True):
    """Run a suite (a name or a .toml path) and return the Run; re-running on the same `out` resumes.

    data: None (the suite's own data), a recordings directory, or a Dataset in memory (from
    simulate() or load_recordings(); its name and fingerprint are recorded, and its manifest
    says data.source = "memory:<name>"). overrides: {"key.path": value} or "key=value" strings,
    as `--set`. write: also write the tables, figures and summary.json into the folder (as the
    CLI does).
    """
    from fewshotgait.config import resolve_run
    from fewshotgait.harness.executors import make_executor
    from fewshotgait.harness.registry import discover
    from fewshotgait.results.run_folder import default_out
    from fewshotgait.harness.tuned_lrs import pinned_methods
    from fewshotgait.report.bundle import write_outputs
    from fewshotgait.util.progress import Progress
    from fewshotgait.workflows.run import run_config

    sets = override_strings(overrides)
    registry = discover()
    in_memory = isinstance(data, Dataset)
    config = resolve_run(suite, sets, None if in_memory or data is None else str(data), seed, registry)
    if in_memory:
        config = config.replace(data=config.data.replace(source=f"memory:{data.name}"))
    folder_path = Path(out) if out is not None else default_out(config.suite.name)
    folder, failures = run_config(config, registry, folder_path, force=force, progress=Progress(enabled=progress),
                                  pinned_lr=pinned_methods(sets), tuned_dir=tuned_dir,
                                  executor=make_executor(executor, workers, address, config.run.device),
                                  dataset=data if in_memory else None)
    from fewshotgait.report.run import Run

    result = Run(folder.path.resolve(), failures)  # a notebook may chdir later
    if write:
        write_outputs(folder, result.bundle)
    return result


# ------------------------------------------------------------------------------------- results
def _path_of(run) -> Path:
    return Path(getattr(run, "path", run))


def load_run(run) -> pa.Table:
    """The records of a run folder (complete cells only) as a pyarrow Table, one row per evaluated
    point; `.to_pandas()` gives a DataFrame when pandas is installed."""
    from fewshotgait.report.run import Run

    handle = Run(_path_of(run))
    handle.manifest  # refuses a folder that is not a run
    return handle.records()


def summary(run) -> dict[str, pa.Table]:
    """Every table of a run as data (pyarrow Tables, long form): fewshotgait.report.run.Run.summary."""
    from fewshotgait.report.run import Run

    return (run if isinstance(run, Run) else Run(_path_of(run))).summary()
