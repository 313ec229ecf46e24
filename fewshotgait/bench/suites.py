"""The suites of `fewshotgait bench`, run end to end through the CLI in subprocesses: the quick
suite timed, its adaptation and evaluation again at eval_stride 1 and 5 (pre-training cached), and
the quick suite under --precision bf16; how far their tables move."""
from __future__ import annotations

import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from fewshotgait.results.metrics import metric_names
from fewshotgait.results.records import Record
from fewshotgait.report.aggregation import across_subjects, ok
from fewshotgait.util.atomic import atomic_write_text

# A suite small enough for --smoke (seconds per run).
SMOKE_SUITE = """
[suite]
description = "bench --smoke"
[data]
window = 50
[data.simulator]
subjects = 3
treadmill_seconds = 12.0
treadmill_trials_per_condition = 1
stair_trials = 1
[run]
methods = ["maml", "tl", "de"]
repeats = 1
eval_stride = 5
[grid]
calibration_seconds = [1.5]
steps = [0, 2]
[model]
conv_filters = 8
feature_dim = 32
head_hidden = 16
[maml]
meta_epochs = 1
meta_batch = 8
n_support = 20
n_query = 30
[supervised]
max_epochs = 1
samples_per_epoch = 1000
validation_windows = 300
bn_stat_windows = 1000
"""


def run_cli(args: list[str], timeout: float) -> tuple[float, subprocess.CompletedProcess]:
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "fewshotgait.cli", *args], capture_output=True, text=True,
                          timeout=timeout)
    if proc.returncode != 0:
        raise RuntimeError(f"fewshotgait {' '.join(args)} failed: {proc.stderr.strip()[-2000:]}")
    return time.perf_counter() - start, proc


def suite_summary(records: list[Record]) -> dict:
    """The tables' mean across subjects (aggregation.across_subjects), per (method, calibration seconds, steps)."""
    points: dict = {}
    for r in ok(records):
        points.setdefault((r["calibration_seconds"], r["steps"]), []).append(r)
    out: dict = {}
    for (seconds, steps), chosen in points.items():
        for metric in metric_names():
            for method, interval in across_subjects(chosen, metric).items():
                out.setdefault((method, seconds, steps), {})[metric] = interval["mean"]
    return out


def summary_change(a: dict, b: dict) -> dict:
    """How far two suite_summary results differ, over the cells both have."""
    keys = sorted(set(a) & set(b))
    acc = [abs(a[k][m] - b[k][m]) * 100 for k in keys for m in ("phase_accuracy", "mode_accuracy")]
    deg = [abs(a[k]["incline_rmse"] - b[k]["incline_rmse"]) for k in keys]
    return {"cells_compared": len(keys),
            "max_accuracy_change_pp": round(max(acc), 3), "mean_accuracy_change_pp": round(float(np.mean(acc)), 3),
            "max_incline_rmse_change_deg": round(max(deg), 4),
            "mean_incline_rmse_change_deg": round(float(np.mean(deg)), 4)}


def bench_suites(smoke: bool, workdir: Path, timeout: float, device: str = "auto") -> dict:
    """The quick suite end to end (timed), then its adaptation and evaluation again at stride 1 and
    5 with the pre-training cached: the metric change of the stride and the time it saves."""
    from fewshotgait.results.run_folder import RunFolder

    if smoke:
        suite = workdir / "smoke.toml"
        atomic_write_text(suite, SMOKE_SUITE)
        suite_arg = str(suite)
    else:
        suite_arg = "quick"
    suite_args = ["--suite", suite_arg, "--device", device]  # the bench's device (bench --device)
    first = workdir / "stride5"
    quick_s, _ = run_cli(["run", *suite_args, "--out", str(first)], timeout)
    stride = {}
    for s in (1, 5):
        folder = workdir / f"cached-stride{s}"
        (folder / "artifacts").mkdir(parents=True)
        for artifact in (first / "artifacts").glob("*.pt"):
            shutil.copy(artifact, folder / "artifacts" / artifact.name)
        seconds, _ = run_cli(["run", *suite_args, "--set", f"run.eval_stride={s}", "--out", str(folder)],
                             timeout)
        stride[s] = (seconds, suite_summary(RunFolder(folder).read_records()))
    # bf16 end to end, pre-training included: its speed and its whole effect on the metrics.
    try:
        bf16_s, _ = run_cli(["run", *suite_args, "--precision", "bf16", "--out", str(workdir / "bf16")],
                            timeout)
        bf16 = {"fp32_s": round(quick_s, 1), "bf16_s": round(bf16_s, 1), "speedup": round(quick_s / bf16_s, 2),
                **summary_change(suite_summary(RunFolder(workdir / "bf16").read_records()),
                                 suite_summary(RunFolder(first).read_records()))}
    except RuntimeError as exc:  # a failed bf16 cell is a finding to report, not a reason to lose the bench
        bf16 = {"error": str(exc)[-500:]}
    return {
        "quick_suite_s": round(quick_s, 1),
        "bf16_quick_suite": bf16,
        "eval_stride": {
            "suite": "quick" if not smoke else "smoke", "stride": 5,
            **summary_change(stride[5][1], stride[1][1]),
            "adapt_and_evaluate_s_stride1": round(stride[1][0], 1),
            "adapt_and_evaluate_s_stride5": round(stride[5][0], 1),
            "saved_s": round(stride[1][0] - stride[5][0], 1),
            "note": "whole CLI runs with pre-training loaded from the stride-5 run's artifacts",
        },
    }
