"""The step-rule study's criterion (docs/results/2026-12-18-step-rule-study.md, unchanged) applied to
inner-fold validation subjects only: no outer held-out subject is scored.

    python scripts/step_rule_inner.py OUT        # the quick scale: every reading, OUT/inner.json, the table
    python scripts/step_rule_inner.py OUT --scale study --shard 0/2 &   # the study's scale, alpha and beta
    python scripts/step_rule_inner.py OUT --scale study --shard 1/2     #   tuned per reading, nested (resumable)
    python scripts/step_rule_inner.py OUT --scale study --part verdict  # OUT/inner.json and the table

For each outer fold O of the suite, its inner fold as tuning draws it (tune.inner_folds, seed 0:
validation subject V, training subjects the others but O) is one run of the suite on the data without
O, V held out. Each reading (finetune.step) runs those inner folds at the paper's stated lrs; the
criterion (effective, sound, admissible; the default the reading admissible for most of MAML, RI, TL
and SFT, ties by fewer diverged records, then sum, minibatch, mean) is applied to the validation
subjects' S3 values, as written in the study.

At the study's scale (`--scale study`: the study's data, budgets and held-out subjects S01, S05 and
S09, docs/results/2026-12-18-step-rule-study.md) each reading is one `reproduce` per outer fold O on the
data without O, V its only fold: alpha and then beta of MAML and FOMAML are tuned under that reading on
an inner fold of V's training subjects (nested: neither O nor V is scored while they are chosen), then V
is adapted at the paper's stated lrs, as the study tuned and ran them. The grid is the S3 point the
criterion reads (3.5 s; 0 and 4 steps), which scores the same adaptation runs as the study's full grid.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from fewshotgait.api import run_suite
from fewshotgait.config import resolve_run
from fewshotgait.data.datasets import dataset_for
from fewshotgait.data.schema import Dataset
from fewshotgait.harness.cells import Harness
from fewshotgait.harness.registry import discover
from fewshotgait.report.aggregation import aggregate
from fewshotgait.results.run_folder import RunFolder
from fewshotgait.tuning.objective import inner_folds, tuning_config

SUITE = "quick"
SETS = {"run.methods": ["maml", "fomaml", "ri", "de", "tl", "sft"], "run.repeats": 1,
        "grid.calibration_seconds": [3.5], "grid.steps": [0, 4], "tune.use_tuned": False}
READINGS = ("mean", "sum", "minibatch")
COUNTED = ("maml", "ri", "tl", "sft")
METRICS = ("phase_accuracy", "mode_accuracy", "incline_rmse")
ORDER = ("sum", "minibatch", "mean")

# The study's scale (scripts/step_rule_study.sh), less its tuned outer fold: here every outer fold tunes
# its own alpha and beta, nested.
STUDY_SUITE = "paper"
STUDY_HELD_OUT = ["S01", "S05", "S09"]
STUDY_SETS = {"run.methods": ["maml", "fomaml", "ri", "de", "tl", "sft"], "run.repeats": 1,
              "grid.calibration_seconds": [3.5], "grid.steps": [0, 4], "tune.use_tuned": True,
              "data.simulator.treadmill_trials_per_condition": 1, "data.simulator.treadmill_seconds": 60.0,
              "maml.meta_epochs": 20, "fomaml.meta_epochs": 20,
              "supervised.samples_per_epoch": 20000, "supervised.max_epochs": 15,
              "tune.reproduce": ["inner_lr", "meta_lr"], "tune.budget": 4, "tune.meta_epochs": 8}


def as_sets(sets: dict) -> list[str]:
    return [f"{k}={json.dumps(v) if not isinstance(v, bool) else str(v).lower()}" for k, v in sets.items()]


def the_inner_folds(suite: str = SUITE, sets: dict = SETS):
    registry = discover()
    config = resolve_run(suite, as_sets(sets), None, None, registry)
    dataset = dataset_for(config)
    with __import__("tempfile").TemporaryDirectory() as tmp:
        harness = Harness(tuning_config(config), registry, dataset, RunFolder(tmp))
        return dataset, [(f.outer, f.fold.held_out, list(f.fold.train_subjects)) for f in inner_folds(harness)]


def without(dataset: Dataset, outer: str) -> Dataset:
    return Dataset(name=f"{dataset.name}-without-{outer}", fs_hz=dataset.fs_hz, channels=dataset.channels,
                   trials=[t for t in dataset.trials if t.subject != outer])


def s3_records(path: Path, validation: str, outer: str) -> list[dict]:
    records = [r for r in RunFolder(path).read_records() if r.get("calibration_seconds") == 3.5]
    assert {r["subject"] for r in records} == {validation} and outer not in {r["subject"] for r in records}
    return records


def run_reading(reading: str, dataset: Dataset, folds, out: Path) -> dict:
    per_fold = {}
    for outer, validation, train in folds:
        # The process's own threads, in this process: what the committed data were computed with (this
        # script shards itself with --shard, one process per core), before run.threads = 1 and
        # --executor auto became the defaults.
        overrides = {**SETS, "finetune.step": reading, "run.folds": [validation], "run.threads": "auto"}
        run = run_suite(SUITE, data=without(dataset, outer), out=out / reading / f"outer-{outer}",
                        overrides=overrides, progress=False, write=False, executor="local")
        per_fold[outer] = {"validation": validation, "train": train, "records": s3_records(run.path, validation, outer)}
    return per_fold


def study_folds():
    sets = {**STUDY_SETS, "run.folds": STUDY_HELD_OUT}
    return the_inner_folds(STUDY_SUITE, sets)


def study_job(reading: str, dataset: Dataset, outer: str, validation: str, out: Path) -> Path:
    """One outer fold of one reading at the study's scale: `reproduce` on the data without `outer`,
    `validation` its only fold; resumes in its folder."""
    from fewshotgait.util.progress import Progress
    from fewshotgait.workflows.reproduce import reproduce

    registry = discover()
    sets = as_sets({**STUDY_SETS, "finetune.step": reading, "run.folds": [validation]})
    data = without(dataset, outer)
    config = resolve_run(STUDY_SUITE, sets, None, None, registry)
    config = config.replace(data=config.data.replace(source=f"memory:{data.name}"))
    folder = out / reading / f"outer-{outer}"
    result = reproduce(config, registry, folder, overrides=sets, progress=Progress(enabled=False), dataset=data)
    return result.folder.path


def study_jobs():
    dataset, folds = study_folds()
    return dataset, folds, [(reading, outer, validation) for reading in READINGS for outer, validation, _ in folds]


def study_run(out: Path, shard: int, shards: int) -> None:
    dataset, _, jobs = study_jobs()
    for reading, outer, validation in jobs[shard::shards]:
        study_job(reading, dataset, outer, validation, out)


def study_verdict(out: Path) -> None:
    from fewshotgait.workflows.reproduce import RUN

    _, folds, _ = study_jobs()
    results = {}
    for reading in READINGS:
        per_fold = {outer: {"validation": validation, "train": train,
                            "records": s3_records(out / reading / f"outer-{outer}" / RUN, validation, outer)}
                    for outer, validation, train in folds}
        results[reading] = judged(per_fold)
    finish(out, STUDY_SUITE, STUDY_SETS, folds, results)


def judged(per_fold: dict) -> dict:
    methods = sorted({r["method"] for f in per_fold.values() for r in f["records"]})
    return {"judged": {m: judge(per_fold, m) for m in methods},
            "diverged_all": sum(r["status"] == "diverged" for f in per_fold.values() for r in f["records"])}


def judge(per_fold: dict, method: str) -> dict:
    at = {}
    for metric in METRICS:
        values = {}
        for steps in (0, 4):
            groups = [[r for r in f["records"] if r["method"] == method and r["steps"] == steps and r["status"] == "ok"]
                      for f in per_fold.values()]
            chosen = [aggregate(g, metric, "per_condition") for g in groups if g]
            values[steps] = sum(chosen) / len(chosen) if chosen else float("nan")
        at[metric] = (values[0], values[4])
    diverged = sum(r["status"] == "diverged" for f in per_fold.values() for r in f["records"] if r["method"] == method)
    moved = (abs(at["phase_accuracy"][1] - at["phase_accuracy"][0]) > 0.01
             or abs(at["mode_accuracy"][1] - at["mode_accuracy"][0]) > 0.01
             or abs(at["incline_rmse"][1] - at["incline_rmse"][0]) > 0.5)
    return {"at": at, "diverged": diverged, "effective": moved, "sound": diverged == 0,
            "admissible": moved and diverged == 0}


def quick(out: Path) -> None:
    dataset, folds = the_inner_folds()
    results = {reading: judged(run_reading(reading, dataset, folds, out)) for reading in READINGS}
    finish(out, SUITE, SETS, folds, results)


def finish(out: Path, suite: str, sets: dict, folds, results: dict) -> None:
    score = {reading: sum(results[reading]["judged"][m]["admissible"] for m in COUNTED) for reading in READINGS}
    chosen = sorted(READINGS, key=lambda r: (-score[r], results[r]["diverged_all"], ORDER.index(r)))[0]
    document = {"suite": suite, "sets": sets, "inner_folds": [{"outer": o, "validation": v, "train": t}
                                                              for o, v, t in folds],
                "results": results, "admissible_counted": score, "chosen": chosen}
    (out / "inner.json").write_text(json.dumps(document, indent=2, default=float) + "\n")
    print("inner folds: " + "; ".join(f"outer {o}: validation {v}, train {', '.join(t)}" for o, v, t in folds))
    print("\n| reading | method | phase acc 0 -> 4 | mode acc 0 -> 4 | incline RMSE 0 -> 4 | diverged (S3) |"
          " effective | sound | admissible |\n|---|---|---|---|---|---|---|---|---|")
    for reading in READINGS:
        for method, j in results[reading]["judged"].items():
            a = j["at"]
            print(f"| {reading} | {method}{'' if method in COUNTED else ' (not counted)'} |"
                  f" {a['phase_accuracy'][0]:.3f} -> {a['phase_accuracy'][1]:.3f} |"
                  f" {a['mode_accuracy'][0]:.3f} -> {a['mode_accuracy'][1]:.3f} |"
                  f" {a['incline_rmse'][0]:.2f} -> {a['incline_rmse'][1]:.2f} | {j['diverged']} |"
                  f" {j['effective']} | {j['sound']} | {j['admissible']} |")
    print(f"\nadmissible for MAML, RI, TL, SFT: {score}; diverged records, all methods:"
          f" { {r: results[r]['diverged_all'] for r in READINGS} }; chosen: {chosen}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--scale", choices=["quick", "study"], default="quick")
    parser.add_argument("--part", choices=["run", "verdict"], default="run")
    parser.add_argument("--shard", default="0/1", help="I/N: this worker's share of the study-scale jobs")
    args = parser.parse_args()
    shard, shards = (int(x) for x in args.shard.split("/"))
    args.out.mkdir(parents=True, exist_ok=True)
    if args.scale == "quick":
        quick(args.out)
    elif args.part == "run":
        study_run(args.out, shard, shards)
    else:
        study_verdict(args.out)


if __name__ == "__main__":
    main()
