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
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import pyarrow as pa

from fewshotgait.data.schema import PHASES, Dataset
from fewshotgait.errors import ConfigError
from fewshotgait.harness.records import FIELDS, NESTED

if TYPE_CHECKING:  # the API stays light: the report is imported when a run's tables are asked for
    from fewshotgait.report.tables import ReportBundle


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


@dataclass
class Run:
    """A run folder: its manifest, the cells that failed in this session, and its results."""

    path: Path
    failures: list[dict] = field(default_factory=list)
    _bundle: ReportBundle | None = field(default=None, repr=False)  # built on first use

    @property
    def folder(self):
        from fewshotgait.harness.run_folder import RunFolder

        return RunFolder(self.path)

    @property
    def manifest(self) -> dict:
        return self.folder.run_manifest()

    @property
    def config(self):
        """The run's configuration, typed (fewshotgait.config.Config)."""
        return self.folder.config()

    def records(self) -> pa.Table:
        return load_run(self.path)

    def summary(self) -> dict[str, pa.Table]:
        return summary(self)

    def bundle(self) -> ReportBundle:
        """The tables and figures' data, as fewshotgait.report.bundle.rebuild gives them."""
        from fewshotgait.report.bundle import rebuild

        if self._bundle is None:
            self._bundle = rebuild(self.folder)
        return self._bundle

    def __repr__(self) -> str:
        return f"Run({str(self.path)!r}, failures={len(self.failures)})"


def run_suite(suite: str = "quick", data: Dataset | str | Path | None = None, out: str | Path | None = None,
              overrides: Mapping | Iterable[str] | None = None, seed: int | None = None, force: bool = False,
              executor: str = "local", workers: int | None = None, address: str | None = None,
              tuned_dir: str | Path | None = None, progress: bool = True, write: bool = True) -> Run:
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
    from fewshotgait.harness.run_folder import default_out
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
                                  executor=make_executor(executor, workers, address),
                                  dataset=data if in_memory else None)
    result = Run(folder.path.resolve(), failures)  # a notebook may chdir later
    if write:
        write_outputs(folder, result.bundle())
    return result


# ------------------------------------------------------------------------------------- results
def _path_of(run) -> Path:
    if isinstance(run, Run):
        return run.path
    return Path(getattr(run, "path", run))


# The records' one-value fields (fewshotgait.harness.records), the cell first; cell_records is bookkeeping.
RECORD_FIELDS = ("cell", *(f for f in FIELDS if f not in (*NESTED, "cell", "cell_records")))


def flatten(record: dict) -> dict:
    """One record as flat columns: its fields, the metrics by name, confusion, divergence_* (a
    diverged point's bound), timing_* and deploy_* (the deployment block)."""
    from fewshotgait.harness.metrics import METRICS  # here: importing the API stays light (no torch)

    row = {k: record.get(k) for k in RECORD_FIELDS}
    metrics = record.get("metrics") or {}
    for key in (*METRICS, "n"):
        row[key] = metrics.get(key)
    row["confusion"] = record.get("confusion")
    for key, value in (record.get("divergence") or {}).items():  # only on a diverged point
        row[f"divergence_{key}"] = value
    timing = dict(record.get("timing") or {})
    deploy = timing.pop("deployment", None) or {}
    for key, value in timing.items():
        row[f"timing_{key}"] = value
    for key, value in deploy.items():
        row[f"deploy_{key}"] = value
    return row


def load_run(run) -> pa.Table:
    """The records of a run folder (complete cells only) as a pyarrow Table, one row per evaluated
    point; `.to_pandas()` gives a DataFrame when pandas is installed."""
    from fewshotgait.harness.run_folder import RunFolder

    path = _path_of(run)
    folder = RunFolder(path)
    folder.run_manifest()  # refuses a folder that is not a run
    rows = [flatten(r) for r in folder.read_records()]
    columns = list(dict.fromkeys(k for row in rows for k in row)) or list(RECORD_FIELDS)
    return pa.table({c: pa.array([row.get(c) for row in rows]) for c in columns})


def table_rows(table) -> list[dict]:
    """A tables.Table in long form: one row per metric, method and column."""
    rows = []
    for metric, by_method in table.cells.items():
        for method in table.methods:
            ranks = {c: table.ranks(metric, c).get(method) for c in table.columns}
            for column in table.columns:
                cell = by_method[method].get(column)
                if cell:
                    rows.append({"metric": metric, "method": method, "column": str(column),
                                 "mean": cell["mean"], "lo": cell["lo"], "hi": cell["hi"],
                                 "half_width": cell.get("half_width"), "n": cell["n"], "rank": ranks[column]})
    return rows


def summary(run) -> dict[str, pa.Table]:
    """Every table of a run as data (pyarrow Tables, long form): "s1", "s2", "s3_subjects",
    "s3_modes" (those the records support; columns metric, method, column, mean, lo, hi,
    half_width, n, rank), "summary" (the S3 point: interval, Wilcoxon p raw and Holm-adjusted,
    best), "deployment" (per method) and "confusion" (method, true, predicted, count)."""
    from fewshotgait.harness.run_folder import RunFolder
    from fewshotgait.report.bundle import rebuild

    bundle = rebuild(RunFolder(_path_of(run)))
    out = {key: pa.Table.from_pylist(table_rows(table)) for key, table in bundle.tables.items()}
    if bundle.summary:
        rows = []
        for metric, block in bundle.summary["metrics"].items():
            for method, cell in block["methods"].items():
                rows.append({"metric": metric, "method": method, "mean": cell["mean"], "lo": cell["lo"],
                             "hi": cell["hi"], "n": cell["n"], "best": block["best"] == method,
                             "wilcoxon_p": cell.get("wilcoxon_p_vs_best"), "wilcoxon_p_holm": cell.get("wilcoxon_p_holm")})
        out["summary"] = pa.Table.from_pylist(rows)
    out["deployment"] = pa.Table.from_pylist([{"method": m, **row} for m, row in bundle.deployment.items()])
    out["confusion"] = pa.Table.from_pylist([
        {"method": method, "true": PHASES[i], "predicted": PHASES[j], "count": int(count)}
        for method, matrix in bundle.confusion.items() for i, row in enumerate(matrix) for j, count in enumerate(row)])
    return out
