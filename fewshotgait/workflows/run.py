"""The job behind `fewshotgait run`: run a resolved configuration into its run folder (the API's
fewshotgait.run_suite resolves a suite and calls this)."""
from __future__ import annotations

from collections.abc import Collection
from pathlib import Path

from fewshotgait.config.tree import Config
from fewshotgait.data.datasets import dataset_for
from fewshotgait.engine import device
from fewshotgait.harness.cells import Harness
from fewshotgait.harness.executors import describe_executor
from fewshotgait.results.run_folder import RunFolder
from fewshotgait.harness.tuned_lrs import resolve_lrs, selection_summary
from fewshotgait.util.progress import Progress


def run_config(config: Config, registry: dict, out: Path, force: bool = False,
              progress: Progress | None = None, pinned_lr: Collection[str] = (),
              tuned_dir: str | Path | None = None, executor=None, dataset=None) -> tuple[RunFolder, list[dict]]:
    """Run every cell not yet done in `out`; returns the folder and the cells that failed.

    A registered tune-lr value (tuned.resolve_lrs) replaces the configured lr of each method not in
    `pinned_lr` (the methods whose lr a --set gives: tuned.pinned_methods). `dataset` (in memory,
    from the Python API) replaces the configured data.
    """
    dataset = dataset if dataset is not None else dataset_for(config)
    folder = RunFolder(out)
    progress = progress or Progress()
    harness = Harness(config, registry, dataset, folder, progress)
    harness.config, lrs, note = resolve_lrs(harness.config, registry, harness.fingerprint, pinned_lr, tuned_dir,
                                            folds=[f.held_out for f in harness.folds])
    harness.use_values(lrs)  # each fold's own tuned values; refuses one chosen with its held-out subject
    if note:
        progress.log(note)
    plan = harness.plan()  # refuses an impossible grid before anything is written
    for item in plan.excluded:
        progress.log(f"warning: trial {item['subject']}/{item['trial']} ({item['frames']} frames) is too short for"
                     f" {item['calibration_seconds']:g} s of calibration and is left out of that point")
    for item in plan.left_out:
        progress.log(f"warning: subject {item['subject']}: no trial is long enough for {item['calibration_seconds']:g} s"
                     f" of calibration plus {config.run.min_evaluation_seconds:g} s of evaluation; the subject is"
                     " left out of that grid point")
    with folder.lock("run"):  # one writer per run folder
        changed = folder.prepare({**harness.manifest(plan), "lr": lrs, "selection": selection_summary(lrs)},
                                 force=force, registry=registry)
        if changed:
            progress.log(f"note: {folder.path} was run with other {', '.join(changed)}; its records do not depend"
                         " on them, so they are kept, and its tables follow this run's settings")
        folder.compact()
        # Said once the run starts: bad input before it stays one line on stderr.
        progress.log(f"device: {device.describe(harness.device)} (run.device)")
        progress.log(f"executor: {describe_executor(executor, config.run.threads)} (--executor, run.threads)")
        # run.threads for every computation of the run (each worker applies the same count): compute_scope
        # sets it too, and this keeps it from toggling between scopes and covers the scoring between them.
        with progress, device.threads(config.run.threads):
            failures = harness.run_cells(executor)
    return folder, failures
