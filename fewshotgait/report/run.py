"""The one handle on a run folder that every reader uses: the Python API's `fewshotgait.Run`, `report`,
`compare` and `reproduce`. It reads through fewshotgait.results.run_folder.RunFolder (the folder's
files, which the harness writes) and gives the run's manifest, its typed configuration, its records,
and its report bundle (the tables), each read once, when first asked for."""
from __future__ import annotations

import functools
from pathlib import Path

from fewshotgait.config.tree import Config
from fewshotgait.data.schema import PHASES
from fewshotgait.errors import FewShotGaitError
from fewshotgait.report.bundle import rebuild
from fewshotgait.report.aggregation import point_records, subject_aggregates
from fewshotgait.report.tables import ReportBundle
from fewshotgait.results.run_folder import RunFolder

S3_MODES, S3_SUBJECTS = "s3_modes", "s3_subjects"


class Run:
    """A run folder, read: `.path`, `.failures` (the cells that failed in the session that made it, when
    it was made in this process), `.manifest`, `.config`, `.records()`, `.bundle`, `.summary()`."""

    def __init__(self, path: str | Path, failures: list[dict] | None = None):
        self.path = Path(path)
        self.failures = list(failures or [])
        self.folder = RunFolder(self.path)

    @classmethod
    def open(cls, path: str | Path) -> Run:
        """A run folder's handle, refusing in one line anything that is not one (a reproduce or tune-lr
        folder, a folder without records)."""
        folder = RunFolder(path)
        manifest = folder.read_manifest()
        if manifest is None and (folder.path / "run" / "manifest.json").is_file():
            raise FewShotGaitError(f"{folder.path}: a reproduce folder, not a run folder; its run is {folder.path / 'run'}")
        if manifest is not None and manifest.get("kind") == "tune-lr":
            raise FewShotGaitError(f"{folder.path}: a tune-lr folder, not a run folder"
                                   " (compare reads `fewshotgait run` output)")
        run = cls(folder.path)
        if manifest is not None:
            run.config  # refuses a manifest that is not a run's
        run.bundle  # refuses a folder without a manifest or records
        return run

    # ------------------------------------------------------------------------------ the folder
    @functools.cached_property
    def manifest(self) -> dict:
        return self.folder.run_manifest()

    @functools.cached_property
    def config(self) -> Config:
        """The run's configuration, typed (an older folder's as the configuration it ran)."""
        return self.folder.config()

    def records(self):
        """The records of complete cells as a pyarrow Table, one row per evaluated point (the API's)."""
        from fewshotgait.results.records import as_table

        return as_table(self.folder.read_records())

    @functools.cached_property
    def bundle(self) -> ReportBundle:
        """The tables and figures' data (fewshotgait.report.bundle.rebuild)."""
        return rebuild(self.folder)

    def summary(self) -> dict:
        """Every table of the run as pyarrow Tables (long form): summary_tables."""
        return summary_tables(self.bundle)

    def render(self, fmt: str, console=None, out: str | Path | None = None) -> str | None:
        """The run's report in a registered format (fewshotgait.report.formats)."""
        from fewshotgait.report.formats import render_report

        return render_report(self, fmt, console, out)

    # ----------------------------------------------------------------------- its S3 point (compare)
    @property
    def point(self) -> tuple[float, int]:
        return float(self.config.report.s3_calibration_seconds), int(self.config.report.s3_steps)

    @property
    def aggregate(self) -> str:
        return self.bundle.aggregate

    def cell(self, key: str, metric: str, method: str, column: str) -> dict | None:
        """One cell of table `key` (S3_MODES or S3_SUBJECTS), or None where the run has none."""
        table = self.bundle.tables.get(key)
        if table is None:
            return None
        cell = table.cells.get(metric, {}).get(method, {}).get(column)
        return cell if cell and cell.get("mean") is not None else None

    def columns(self, key: str) -> list[str]:
        table = self.bundle.tables.get(key)
        return [] if table is None else [c for c in table.columns if c != "Average"]

    def methods(self) -> list[str]:
        table = self.bundle.tables.get(S3_SUBJECTS)
        return [] if table is None else list(table.methods)

    @functools.cached_property
    def point_records(self) -> list[dict]:
        """The run's records at its S3 point that its tables average."""
        return point_records(self.folder.read_records(), *self.point)

    def subject_values(self, metric: str, mode: str | None = None) -> dict[tuple[str, str], float]:
        """(method, subject) -> the subject's aggregate at the S3 point (within `mode` if given)."""
        records = self.point_records
        if mode is not None:
            records = [r for r in records if r["mode"] == mode]
        return subject_aggregates(records, metric, self.aggregate)

    def __repr__(self) -> str:
        return f"Run({str(self.path)!r}, failures={len(self.failures)})"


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


def summary_tables(bundle: ReportBundle) -> dict:
    """Every table of a run as data (pyarrow Tables, long form): "s1", "s2", "s3_subjects",
    "s3_modes" (those the records support; columns metric, method, column, mean, lo, hi,
    half_width, n, rank), "summary" (the S3 point: interval, Wilcoxon p raw and Holm-adjusted,
    best), "deployment" (per method) and "confusion" (method, true, predicted, count)."""
    import pyarrow as pa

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
