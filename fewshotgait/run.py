"""The jobs behind `fewshotgait run` and `fewshotgait report`: resolve, execute, write outputs."""
from __future__ import annotations

import copy
import json
import time
from collections.abc import Collection
from pathlib import Path

from .atomic import atomic_write_text
from .config import read_suite, resolve
from .datasets import load_data
from .errors import FewShotGaitError
from .harness import Harness
from .progress import Progress
from .registry import discover
from .results import RunFolder
from .tables import build
from .tuning import resolve_lrs

REPORT_FORMATS = ("rich", "markdown", "latex", "csv", "json")


def resolve_run(suite: str, overrides: list[str], data_dir: str | None, seed: int | None, registry: dict) -> dict:
    suite_config, path = read_suite(suite)
    extra = list(overrides)
    if seed is not None:
        extra.append(f"run.seed={seed}")
    if data_dir is not None:
        extra.append(f"data.source={json.dumps(str(Path(data_dir).resolve()))}")
    config = resolve(suite_config, extra, registry, source=str(path))
    config["suite"]["name"] = config["suite"]["name"] or path.stem
    return config


def dataset_for(config: dict):
    data = config["data"]
    if data["source"].startswith("memory:"):
        raise FewShotGaitError(f"the run used an in-memory dataset ({data['source']!r}): pass it again (--data DIR"
                               " on the command line, data= in Python)")
    source = None if data["source"] == "simulator" else data["source"]
    return load_data(source, window=data["window"], simulator_overrides=data["simulator"], seed=data["seed"])


def default_out(config: dict) -> Path:
    return Path("results") / f"{config['suite']['name']}-{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime())}"


def run_suite(config: dict, registry: dict, out: Path, force: bool = False,
              progress: Progress | None = None, pinned_lr: Collection[str] = (),
              tuned_dir: str | Path | None = None, executor=None, dataset=None) -> tuple[RunFolder, list[dict]]:
    """Run every cell not yet done in `out`; returns the folder and the cells that failed.

    A registered tune-lr value (tuning.resolve_lrs) replaces the configured lr of each method not in
    `pinned_lr` (the methods whose lr a --set gives: tuning.pinned_methods). `dataset` (in memory,
    from the Python API) replaces the configured data.
    """
    dataset = dataset if dataset is not None else dataset_for(config)
    folder = RunFolder(out)
    progress = progress or Progress()
    harness = Harness(copy.deepcopy(config), registry, dataset, folder, progress)
    lrs, note = resolve_lrs(harness.config, registry, harness.fingerprint, pinned_lr, tuned_dir)
    if note:
        progress.log(note)
    plan = harness.plan()  # refuses an impossible grid before anything is written
    for item in plan.excluded:
        progress.log(f"warning: trial {item['subject']}/{item['trial']} ({item['frames']} frames) is too short for"
                     f" {item['calibration_seconds']:g} s of calibration and is left out of that point")
    for item in plan.left_out:
        progress.log(f"warning: subject {item['subject']}: no trial is long enough for {item['calibration_seconds']:g} s"
                     f" of calibration plus {config['run']['min_evaluation_seconds']:g} s of evaluation; the subject is"
                     " left out of that grid point")
    with folder.lock("run"):  # one writer per run folder
        folder.prepare({**harness.manifest(plan), "lr": lrs}, force=force)
        folder.compact()
        with progress:
            failures = harness.run(executor)
    return folder, failures


def report(folder: RunFolder) -> dict:
    """Every table and figure of a run, rebuilt from records.jsonl (and the manifest's report settings)."""
    manifest = folder.read_manifest()
    if manifest is None:
        raise FewShotGaitError(f"{folder.path}: no manifest.json (not a fewshotgait run folder)")
    records = folder.read_records()
    if not records:
        raise FewShotGaitError(f"{folder.path}: no complete records yet")
    # Points that failed or diverged are listed as such by the reports, never averaged in.
    built = build(records, manifest["config"]["report"])
    note = left_out_note(manifest.get("left_out", []))
    if note:
        for table in built["tables"].values():
            table.notes.append(note)
    return built


def left_out_note(left_out: list[dict]) -> str:
    """The subjects left out of grid points (trials too short), as a table note; '' if none."""
    by_length: dict[float, list[str]] = {}
    for item in left_out:
        by_length.setdefault(item["calibration_seconds"], []).append(item["subject"])
    if not by_length:
        return ""
    return "Left out (no trial long enough): " + "; ".join(
        f"{seconds:g} s calibration: {', '.join(sorted(subjects))}" for seconds, subjects in sorted(by_length.items()))


def write_outputs(folder: RunFolder, built: dict) -> list[Path]:
    """Tables (markdown, csv, LaTeX), summary JSON and figures into the run folder."""
    from .plots import plot_confusions, plot_curves
    from .reporting import export_table

    written = []
    for key, table in built["tables"].items():
        for fmt, suffix in (("markdown", "md"), ("csv", "csv"), ("latex", "tex")):
            path = folder.path / f"table_{key}.{suffix}"
            atomic_write_text(path, export_table(table, fmt))
            written.append(path)
        if key in ("s1", "s2"):
            label = "calibration seconds" if key == "s1" else "fine-tuning steps"
            written.append(plot_curves(table, folder.path / f"fig_{key}.png", label))
    if built["confusion"]:
        written.append(plot_confusions(built["confusion"], built["confusion_point"], folder.path / "fig_confusion.png"))
    if built.get("deployment"):
        from .deployment import markdown

        # Apart from summary.json, which a re-run reproduces exactly: these are timings.
        path = folder.path / "table_deployment.md"
        atomic_write_text(path, markdown(built["deployment"]))
        written.append(path)
        path = folder.path / "deployment.json"
        atomic_write_text(path, json.dumps(built["deployment"], indent=2) + "\n")
        written.append(path)
    path = folder.path / "summary.json"
    atomic_write_text(path, json.dumps(as_json(built), indent=2) + "\n")
    written.append(path)
    return written


def as_json(built: dict) -> dict:
    return {"tables": {k: {"title": t.title, "columns": t.columns, "methods": t.methods, "cells": t.cells,
                           "notes": t.notes} for k, t in built["tables"].items()},
            "summary": built["summary"], "confusion": built["confusion"], "interval": built.get("interval"),
            "confusion_point": built["confusion_point"], "failed": len(built["failed"])}


__all__ = ["resolve_run", "run_suite", "report", "write_outputs", "discover", "default_out", "REPORT_FORMATS"]
