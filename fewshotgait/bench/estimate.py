"""The paper suite's cost for `fewshotgait bench`: what the suite does, counted from its
configuration and data (no training), divided by the rates the micro-benchmarks measured."""
from __future__ import annotations

import tempfile


def paper_counts() -> dict:
    """What the paper suite does, counted from its configuration and data (no training)."""
    from fewshotgait.data.datasets import dataset_for
    from fewshotgait.harness.cells import Harness
    from fewshotgait.harness.config import resolve_run
    from fewshotgait.harness.registry import discover
    from fewshotgait.harness.run_folder import RunFolder

    registry = discover()
    config = resolve_run("paper", [], None, None, registry)
    dataset = dataset_for(config)
    with tempfile.TemporaryDirectory() as tmp:
        harness = Harness(config, registry, dataset, RunFolder(tmp))
        steps = sorted(config["grid"]["steps"])
        folds = []
        for fold in harness.folds:
            tasks = harness.data.tasks_of(fold.train_subjects)
            cal = ev = points = 0
            for repeat in range(config["run"]["repeats"]):
                pts, _ = harness.points(fold, repeat)
                points += len(pts)
                cal += sum(len(p.calibration) for p in pts)
                ev += sum(len(p.evaluation) for p in pts)
            folds.append({"train_tasks": len(tasks), "points": points, "calibration_windows": cal,
                          "evaluation_windows": ev})
    return {"folds": folds, "methods": config["run"]["methods"], "steps": steps, "max_steps": max(steps),
            "meta_epochs": {m: config[m]["meta_epochs"] for m in ("maml", "fomaml")},
            "supervised": {k: config["supervised"][k] for k in ("max_epochs", "samples_per_epoch",
                                                               "validation_windows", "bn_stat_windows")},
            "eval_stride": config["run"]["eval_stride"], "frames": dataset.frames, "trials": len(dataset.trials)}


def resolve_repeats() -> int:
    from fewshotgait.harness.config import resolve_run
    from fewshotgait.harness.registry import discover

    return resolve_run("paper", [], None, None, discover())["run"]["repeats"]


def paper_estimate(counts: dict, rates: dict) -> dict:
    """Seconds = counts / measured rates, per component (supervised epochs at their maximum)."""
    folds = counts["folds"]
    sup = counts["supervised"]
    so = sum(f["train_tasks"] * counts["meta_epochs"]["maml"] for f in folds) / rates["meta_so"]
    fo = sum(f["train_tasks"] * counts["meta_epochs"]["fomaml"] for f in folds) / rates["meta_fo"]
    per_epoch_eval = sup["validation_windows"] + sup["bn_stat_windows"]
    supervised = len(folds) * sup["max_epochs"] * (sup["samples_per_epoch"] / rates["supervised"]
                                                    + per_epoch_eval / rates["eval_single"])
    kinds = {"maml": "calibration", "fomaml": "calibration", "ri": "calibration", "sft": "running", "tl": "frozen"}
    cal_steps = sum(f["calibration_windows"] for f in folds) * counts["max_steps"]
    finetune = sum(cal_steps / rates[f"finetune_{kinds[m]}"] for m in counts["methods"] if m in kinds)
    ev = sum(f["evaluation_windows"] for f in folds)
    n_steps = len(counts["steps"])
    evaluation = sum(ev * (1 if m == "de" else n_steps) for m in counts["methods"]) / rates["eval_predictions"]
    parts = {"meta_train_second_order_s": so, "meta_train_first_order_s": fo, "supervised_pretrain_s": supervised,
             "finetune_s": finetune, "evaluation_s": evaluation}
    return {"total_s": sum(parts.values()), **{k: round(v, 1) for k, v in parts.items()}}


def paper_suite(result: dict) -> dict:
    """The paper suite's estimate from a bench result's measured rates: the result's "paper_suite"
    and "paper_suite_estimate_s" entries."""
    counts = paper_counts()
    units = result["unit_costs"]
    mt = result["meta_train"]["training_step_tasks_per_s"]
    rates = {"meta_so": mt["second_order"], "meta_fo": mt["first_order"], "supervised": result["pretrain_samples_per_s"],
             "eval_single": units["evaluation_windows_per_s_single"],
             "eval_predictions": units["evaluation_window_predictions_per_s"],
             **{f"finetune_{k}": units[f"finetune_window_steps_per_s_{k}"] for k in ("calibration", "running", "frozen")}}
    estimate = paper_estimate(counts, rates)
    suite = {"estimate": estimate, "counts": {k: v for k, v in counts.items() if k != "folds"},
             "per_fold": counts["folds"][0], "folds": len(counts["folds"])}
    total = estimate["total_s"]
    if "cells_total_s" in result["peak_rss"]:
        # Cross-check with the harness itself: the probe's cells are one fold-repeat of the paper
        # suite's adaptation and evaluation, overheads (windows, metrics, records) included.
        measured = result["peak_rss"]["cells_total_s"] * len(counts["folds"]) * resolve_repeats()
        training = total - estimate["finetune_s"] - estimate["evaluation_s"]
        suite["estimate_with_measured_cells_s"] = round(training + measured, 1)
        suite["measured_cells_s"] = round(measured, 1)
        total = max(total, training + measured)  # the stated estimate is the larger one
    return {"paper_suite": suite, "paper_suite_estimate_s": round(total, 1)}
