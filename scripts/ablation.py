"""Ablation of the protocol choices the paper leaves open (`docs/PROTOCOL.md`, "Ablation").

Runs one base configuration, then each alternative choice on the same pre-trained models (the
choices are fine-tuning settings, never pre-training keys, so the base's artifacts are copied and
reused), and writes and prints the S3 averages and the stairs-minus-treadmill difference per method
and variant (ablation.json, ablation.md). What a variant does to the paper's claims is
`fewshotgait compare <out>/<variant> --paper`.

    python scripts/ablation.py --out results/ablation [--suite S3] [--set KEY=VALUE ...]

Variants: base (the suite's defaults: MAML/FOMAML fine-tune at alpha, one full-batch step on the
mean loss, each method's default BatchNorm statistics, the suite's report.aggregate); paper-lr
(MAML/FOMAML at the paper's 3e-4); sum (one full-batch step on the summed loss); minibatch (one
epoch of 32-window batches); bn-swapped (every method with the other BatchNorm statistics);
per-task (the base records aggregated per trial: a report setting, no re-run).
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

from fewshotgait.config import resolve_run
from fewshotgait.results.metrics import METRICS
from fewshotgait.harness.registry import discover
from fewshotgait.harness.tuned_lrs import pinned_methods
from fewshotgait.report.bundle import rebuild
from fewshotgait.report.tables import ReportBundle, build
from fewshotgait.util.atomic import atomic_write_text
from fewshotgait.workflows.run import run_config

VARIANTS = {
    "base": [],
    "paper-lr": ["maml.lr=3e-4", "fomaml.lr=3e-4"],  # the paper's reported fine-tuning lr
    "sum": ["finetune.step='sum'"],
    "minibatch": ["finetune.step='minibatch'", "finetune.batch_size=32"],
    "bn-swapped": ["maml.bn_stats='running'", "fomaml.bn_stats='running'", "ri.bn_stats='running'",
                   "de.bn_stats='calibration'", "tl.bn_stats='calibration'", "sft.bn_stats='calibration'"],
}


def averages(bundle: ReportBundle) -> dict:
    table = bundle.tables["s3_modes"]
    out = {}
    for method in table.methods:
        row = {}
        for metric in METRICS:
            cells = table.cells[metric][method]
            row[metric] = cells["Average"]["mean"]
            stairs = [cells[m]["mean"] for m in ("SA", "SD") if m in cells]
            level = [cells[m]["mean"] for m in ("LW", "RA", "RD") if m in cells]
            row[f"{metric}_stairs_minus_treadmill"] = (sum(stairs) / len(stairs) - sum(level) / len(level)
                                                      if stairs and level else None)
        out[method] = row
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", required=True, type=Path)
    parser.add_argument("--suite", default="S3")
    parser.add_argument("--set", dest="overrides", action="append", default=[])
    args = parser.parse_args()
    registry = discover()
    results, seconds = {}, {}
    for name, extra in VARIANTS.items():
        overrides = args.overrides + extra
        config = resolve_run(args.suite, overrides, None, None, registry)
        out = args.out / name
        if name != "base" and (args.out / "base" / "artifacts").is_dir() and not (out / "artifacts").exists():
            shutil.copytree(args.out / "base" / "artifacts", out / "artifacts")  # same pre-training
        started = time.perf_counter()
        folder, failures = run_config(config, registry, out, pinned_lr=pinned_methods(overrides), tuned_dir=args.out / "none")
        seconds[name] = round(time.perf_counter() - started, 1)
        if failures:
            print(f"{name}: {len(failures)} failed cells", file=sys.stderr)
        results[name] = averages(rebuild(folder))
        if name == "base":
            results["per-task"] = averages(build(folder.read_records(),
                                                 folder.config().report.replace(aggregate="per_task")))
            seconds["per-task"] = 0.0
    document = {"suite": args.suite, "overrides": args.overrides, "seconds": seconds, "variants": results}
    atomic_write_text(args.out / "ablation.json", json.dumps(document, indent=2) + "\n")
    lines = ["| variant | method | phase acc | mode acc | incline RMSE | stairs - treadmill: phase | incline |",
             "|---|---|---|---|---|---|---|"]
    for variant, rows in results.items():
        for method, row in rows.items():
            lines.append(f"| {variant} | {method} | {row['phase_accuracy']:.3f} | {row['mode_accuracy']:.3f} |"
                         f" {row['incline_rmse']:.2f} | {row['phase_accuracy_stairs_minus_treadmill']:+.3f} |"
                         f" {row['incline_rmse_stairs_minus_treadmill']:+.2f} |")
    atomic_write_text(args.out / "ablation.md", "\n".join(lines) + "\n")
    print("\n".join(lines))
    print(f"seconds per variant: {seconds}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
