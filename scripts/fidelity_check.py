"""The rank-agreement check for reduced-fidelity alpha and beta probes (each scale's criterion written
down before it ran: docs/results/2026-12-24-nested-reproduce.md, "The rank-agreement check" and "The
check at the paper's scale").

    python scripts/fidelity_check.py OUT                  # quick scale (40 vs 2 meta-epochs), one process
    python scripts/fidelity_check.py OUT --scale paper    # paper scale (200 vs 10), in parts:
        ... --part search                   # the reduced-fidelity searches (OUT/probes.json)
        ... --part full --shard 0/2 &       # the full-fidelity scores, one shard per worker,
        ... --part full --shard 1/2         #   resumable (OUT/full-<shard>.json after every probe)
        ... --part verdict                  # OUT/fidelity.json and the markdown table

On one inner fold of the scale's data (MAML at FULL meta-epochs), the reduced-fidelity search
(REDUCED meta-epochs, tune.budget probes) chooses its probes for MAML's alpha and, separately, its beta;
each probed value is then scored again at full fidelity on the same inner fold. The criterion is applied
as written there, unchanged between the scales.
"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from scipy.stats import spearmanr

from fewshotgait.config import resolve_run
from fewshotgait.data.datasets import dataset_for
from fewshotgait.harness.cells import Harness
from fewshotgait.harness.registry import discover
from fewshotgait.harness.seeds import derive_seed
from fewshotgait.results.run_folder import RunFolder
from fewshotgait.tuning import objective
from fewshotgait.tuning.job import tuned_range
from fewshotgait.tuning.search import best_probe, search
from fewshotgait.util.atomic import atomic_write_text

METHODS = "run.methods=['maml','fomaml','ri','de','tl','sft']"
# scale -> (suite, full meta-epochs, reduced meta-epochs); the same ratio, 1/20, at both.
SCALES = {"quick": ("quick", 40, 2), "paper": ("paper", 200, 10)}
PARAMETERS = ("inner_lr", "meta_lr")
MIN_RHO, TOP, WITHIN = 0.7, 3, 0.02  # the criterion


def setup(out: Path, scale: str):
    suite, full, _ = SCALES[scale]
    sets = [METHODS, f"maml.meta_epochs={full}", f"fomaml.meta_epochs={full}"]
    registry = discover()
    config = resolve_run(suite, sets, None, None, registry)
    harness = Harness(objective.tuning_config(config), registry, dataset_for(config), RunFolder(out))
    (out / "artifacts").mkdir(parents=True, exist_ok=True)
    fold = objective.inner_folds(harness)[0]
    return harness, registry["maml"].method, fold, sets


def scored(harness: Harness, method, fold, parameter: str, meta_epochs: int, value: float) -> float:
    base = harness.config
    harness.config = base.replace(tune=base.tune.replace(parameter=parameter, meta_epochs=meta_epochs))
    try:
        return objective.score(harness, method, "maml", [fold], value)[0]
    finally:
        harness.config = base


def searched(harness: Harness, method, fold, parameter: str, reduced: int) -> list:
    tune = harness.config.tune
    bounds = tuple(math.log10(b) for b in tuned_range(method, parameter))
    return search(lambda x: scored(harness, method, fold, parameter, reduced, 10 ** x), bounds, tune.budget,
                  tune.initial_points, derive_seed(harness.config.run.seed, "fidelity", parameter), tune.xi)


def verdict(parameter: str, values: list, reduced: list, full: list, kept: int) -> dict:
    rho = float(spearmanr(reduced, full).statistic)
    order = sorted(range(len(full)), key=lambda i: -full[i])
    rank_of_kept = order.index(kept) + 1
    gap = max(full) - full[kept]
    return {"parameter": parameter, "values": values, "reduced": reduced, "full": full,
            "spearman": rho, "kept": kept, "kept_rank_at_full": rank_of_kept, "kept_gap_at_full": gap,
            "passes": bool(rho >= MIN_RHO and rank_of_kept <= TOP and gap <= WITHIN)}


def write_atomic(path: Path, document) -> None:
    atomic_write_text(path, json.dumps(document, indent=2) + "\n")


def part_search(out: Path, scale: str) -> None:
    harness, method, fold, _ = setup(out, scale)
    reduced = SCALES[scale][2]
    document = {}
    for parameter in PARAMETERS:
        probes = searched(harness, method, fold, parameter, reduced)
        document[parameter] = {"values": [p.lr for p in probes], "reduced": [p.objective for p in probes],
                               "kept": best_probe(probes).index}
    write_atomic(out / "probes.json", document)


def jobs(out: Path) -> list[tuple[str, int, float]]:
    probes = json.loads((out / "probes.json").read_text())
    return [(parameter, i, v) for parameter in PARAMETERS for i, v in enumerate(probes[parameter]["values"])]


def part_full(out: Path, scale: str, shard: int, shards: int) -> None:
    mine = jobs(out)[shard::shards]
    path = out / f"full-{shard}.json"
    done = json.loads(path.read_text()) if path.exists() else {}
    # Each shard pre-trains in its own folder: two processes never write one artifact.
    harness, method, fold, _ = setup(out / f"shard-{shard}", scale)
    for parameter, i, value in mine:
        key = f"{parameter}/{i}"
        if key in done:
            continue
        done[key] = scored(harness, method, fold, parameter, SCALES[scale][1], value)
        write_atomic(path, done)


def report(out: Path, scale: str, fold, sets: list, results: list) -> None:
    suite, full, reduced = SCALES[scale]
    document = {"scale": {"suite": suite, "sets": sets, "full_meta_epochs": full, "reduced_meta_epochs": reduced},
                "fold": {"outer": fold.outer, "validation": fold.fold.held_out, "train": list(fold.fold.train_subjects)},
                "criterion": {"min_spearman": MIN_RHO, "kept_in_top": TOP, "kept_within": WITHIN},
                "results": results}
    write_atomic(out / "fidelity.json", document)
    print(f"inner fold: outer {fold.outer}, validation {fold.fold.held_out}, train {', '.join(fold.fold.train_subjects)}")
    for r in results:
        print(f"\n{r['parameter']}: Spearman {r['spearman']:.3f}; kept probe {r['kept'] + 1} is #{r['kept_rank_at_full']}"
              f" at full fidelity, {r['kept_gap_at_full']:.4f} below its best; passes: {r['passes']}\n")
        print(f"| probe | value | objective, {reduced} meta-epochs | objective, {full} meta-epochs |\n|---|---|---|---|")
        for i, (v, a, b) in enumerate(zip(r["values"], r["reduced"], r["full"])):
            print(f"| {i + 1}{' *' if i == r['kept'] else ''} | {v:.3g} | {a:.4f} | {b:.4f} |")


def part_verdict(out: Path, scale: str, shards: int) -> None:
    _, _, fold, sets = setup(out, scale)
    probes = json.loads((out / "probes.json").read_text())
    full = {}
    for shard in range(shards):
        full.update(json.loads((out / f"full-{shard}.json").read_text()))
    missing = [f"{p}/{i}" for p, i, _ in jobs(out) if f"{p}/{i}" not in full]
    if missing:
        raise SystemExit(f"{out}: {len(missing)} full-fidelity scores missing ({', '.join(missing[:4])} ...); run --part full")
    results = [verdict(p, probes[p]["values"], probes[p]["reduced"],
                       [full[f"{p}/{i}"] for i in range(len(probes[p]["values"]))], probes[p]["kept"])
               for p in PARAMETERS]
    report(out, scale, fold, sets, results)


def whole(out: Path, scale: str) -> None:
    """One process, every part in turn (the quick scale's run of 2026-12-24)."""
    harness, method, fold, sets = setup(out, scale)
    _, full, reduced = SCALES[scale]
    results = []
    for parameter in PARAMETERS:
        probes = searched(harness, method, fold, parameter, reduced)
        scores = [scored(harness, method, fold, parameter, full, p.lr) for p in probes]
        results.append(verdict(parameter, [p.lr for p in probes], [p.objective for p in probes], scores,
                               best_probe(probes).index))
    report(out, scale, fold, sets, results)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--scale", choices=sorted(SCALES), default="quick")
    parser.add_argument("--part", choices=["whole", "search", "full", "verdict"], default="whole")
    parser.add_argument("--shard", default="0/1", help="I/N: this worker's share of the full-fidelity scores")
    args = parser.parse_args()
    shard, shards = (int(x) for x in args.shard.split("/"))
    args.out.mkdir(parents=True, exist_ok=True)
    if args.part == "whole":
        whole(args.out, args.scale)
    elif args.part == "search":
        part_search(args.out, args.scale)
    elif args.part == "full":
        part_full(args.out, args.scale, shard, shards)
    else:
        part_verdict(args.out, args.scale, shards)


if __name__ == "__main__":
    main()
