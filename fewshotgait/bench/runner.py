"""`fewshotgait bench`: what the engine costs on this machine, measured side by side with the
naive reference implementations it replaces (fewshotgait.bench.naive, which the tests also check the
engine against), and what that makes the paper's protocol cost.

Every timing is a median over repeats, the reference and the engine alternating in one process so
that a load change on a shared machine hits both. The load average before and after is recorded.
"""
from __future__ import annotations

import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from fewshotgait import model
from fewshotgait.bench.naive import grad_diff, loop_meta_grad, max_metric_diff, naive_meta_test
from fewshotgait.engine import fused, precision
from fewshotgait.engine import metagrad as engine
from fewshotgait.harness.metrics import METRICS, point_metrics
from fewshotgait.harness.records import Record
from fewshotgait.harness.run_folder import machine
from fewshotgait.method import Calibration, Pretrained, predict_many
from fewshotgait.model import FEATURE_EXTRACTOR_FROZEN, Labels, LossWeights, ModelConfig
from fewshotgait.report.tables import across_subjects, ok
from fewshotgait.training import finetune_many

# The performance targets (README "Performance").
TARGETS = {
    "fraction_of_gemm": 0.5,
    "meta_test_speedup": 3.0,
    "eval_stride_pp": 0.5,
    "eval_stride_deg": 0.05,
    "peak_rss_mb": 2048.0,
    "paper_suite_s": 3 * 3600.0,
    "quick_suite_s": 180.0,
}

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


def engine_meta_test(pretrained: Pretrained, calibrations, evaluations, steps, lr, bn, trainable=None):
    """The same metrics as naive_meta_test: one batched fine-tuning of all sets to max(steps) steps,
    every step count scored from it in one pass over the windows."""
    runs = finetune_many(pretrained, calibrations, max(steps), lr, bn=bn, trainable=trainable)
    out = []
    for run, (x, y) in zip(runs, evaluations):
        outputs = predict_many([run[k] for k in steps], x)
        out.append({k: point_metrics(o, y) for k, o in zip(steps, outputs)})
    return out


# ---------------------------------------------------------------------------------------------
# Measurement helpers
# ---------------------------------------------------------------------------------------------


def alternate(fns: dict[str, Callable[[], object]], repeats: int, warmup: int = 1) -> dict[str, float]:
    """Median seconds of each function, calls interleaved (a, b, a, b, ...) after warm-up."""
    for _ in range(warmup):
        for fn in fns.values():
            fn()
    times = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            start = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - start)
    return {name: statistics.median(ts) for name, ts in times.items()}


def gemm_gflops(n: int = 1024, repeats: int = 5, shape: tuple[int, int, int] | None = None) -> float:
    """fp32 GEMM throughput (median) for (m x k) @ (k x n); square n x n by default."""
    m, k, nn = shape or (n, n, n)
    a, b = torch.randn(m, k), torch.randn(k, nn)
    inner = max(1, int(2e9 // (2 * m * k * nn)))  # ~2 GFLOP per timed sample

    def run():
        for _ in range(inner):
            a @ b

    t = alternate({"gemm": run}, repeats)["gemm"]
    return 2 * m * k * nn * inner / t / 1e9


def count_flops(fn: Callable[[], object]) -> int:
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        fn()
    return int(counter.get_total_flops())


def random_labels(shape, g, cfg: ModelConfig, dtype=torch.float32) -> Labels:
    return Labels(torch.randint(0, cfg.n_modes, shape, generator=g), torch.randint(0, cfg.n_phases, shape, generator=g),
                  (10 * torch.randn(shape, generator=g, dtype=torch.float64)).to(dtype))


def random_windows(shape, g, cfg: ModelConfig, dtype=torch.float32):
    return torch.randn(*shape, cfg.channels, cfg.window, generator=g, dtype=torch.float64).to(dtype)


def load_avg() -> list[float]:
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:  # pragma: no cover
        return []


# ---------------------------------------------------------------------------------------------
# The sections
# ---------------------------------------------------------------------------------------------


def bench_meta_train(cfg: ModelConfig, B: int, n: int, m: int, repeats: int, gemm: float, lr: float = 0.01) -> dict:
    g = torch.Generator().manual_seed(0)
    params = model.init_params(cfg, g)
    buffers = model.init_buffers(cfg)
    tasks = engine.TaskBatch(random_windows((B, n), g, cfg), random_labels((B, n), g, cfg),
                             random_windows((B, m), g, cfg), random_labels((B, m), g, cfg))
    one = engine.TaskBatch(*(torch.utils._pytree.tree_map(lambda t: t[:1], f) for f in tasks))
    out = {"meta_batch": B, "n_support": n, "n_query": m, "inner_lr": lr}
    flops = {}
    for name, first_order in (("second_order", False), ("first_order", True)):
        meta = engine.MetaConfig(inner_lr=lr, first_order=first_order, fused=True)
        reference = lambda: loop_meta_grad(params, buffers, tasks, lr, first_order)  # noqa: E731
        fast = lambda: engine.meta_loss_and_grad(params, buffers, tasks, meta)  # noqa: E731
        t = alternate({"loop": reference, "engine": fast}, repeats)
        ref_flops = count_flops(lambda: loop_meta_grad(params, buffers, one, lr, first_order))
        engine_flops = count_flops(fast) / B
        flops[name] = ref_flops
        flops[f"engine_{name}"] = int(engine_flops)
        engine_rate, loop_rate = B / t["engine"], B / t["loop"]
        out[name] = {
            "engine_tasks_per_s": round(engine_rate, 1), "loop_tasks_per_s": round(loop_rate, 1),
            "speedup": round(engine_rate / loop_rate, 2),
            # The model's FLOPs per task (the reference computation) at the engine's rate, over GEMM.
            "fraction_of_gemm": round(engine_rate * ref_flops / 1e9 / gemm, 3),
            "loop_fraction_of_gemm": round(loop_rate * ref_flops / 1e9 / gemm, 3),
            # What the engine itself executes (fewer FLOPs: the folded first layer).
            "engine_own_flops_fraction_of_gemm": round(engine_rate * engine_flops / 1e9 / gemm, 3),
            "max_rel_grad_diff": check_meta_grad(params, buffers, tasks, lr, first_order),
        }
    return {"flops_per_task": flops, "meta_train": out}


def check_meta_grad(params, buffers, tasks, lr: float, first_order: bool, n_tasks: int = 8) -> float:
    """Engine vs loop on the first tasks in float64, max |diff| / max |grad|. (In float32 two correct
    implementations can differ where a ReLU input is within rounding of 0 - the gradient jumps
    there - so exactness is checked in float64.)"""
    d64 = lambda t: t.double() if t.is_floating_point() else t  # noqa: E731
    p = {k: d64(v) for k, v in params.items()}
    b = {k: d64(v) for k, v in buffers.items()}
    sub = engine.TaskBatch(*(torch.utils._pytree.tree_map(lambda t: d64(t[:n_tasks]), f) for f in tasks))
    got = engine.meta_loss_and_grad(p, b, sub, engine.MetaConfig(inner_lr=lr, first_order=first_order, fused=True))[1]
    return float(f"{grad_diff(got, loop_meta_grad(p, b, sub, lr, first_order)[1]):.3g}")


def meta_test_sets(cfg: ModelConfig, sets: int, n_cal: int, n_eval: int, seed: int = 1):
    g = torch.Generator().manual_seed(seed)
    params = model.init_params(cfg, g)
    buffers = model.init_buffers(cfg)
    pretrained = Pretrained(params, buffers)
    # Realistic running statistics (a trained model has them): those of random windows.
    mean, var = model.population_bn_stats(params, buffers, random_windows((512,), g, cfg))
    pretrained.buffers = {**buffers, "bn_mean": mean, "bn_var": var}
    calibrations = [Calibration(random_windows((n_cal,), g, cfg), random_labels((n_cal,), g, cfg)) for _ in range(sets)]
    evaluations = [(random_windows((n_eval,), g, cfg), random_labels((n_eval,), g, cfg)) for _ in range(sets)]
    return pretrained, calibrations, evaluations


def bench_meta_test(cfg: ModelConfig, sets: int, n_cal: int, n_eval: int, steps: list[int], repeats: int,
                    lr: float = 1e-3) -> dict:
    """naive vs engine on the same fine-tunes, for the three ways the built-ins adapt."""
    pretrained, calibrations, evaluations = meta_test_sets(cfg, sets, n_cal, n_eval)
    frozen = [k for k in pretrained.params if k not in FEATURE_EXTRACTOR_FROZEN]
    modes = {"maml/fomaml/ri (calibration BN)": ("calibration", None), "sft (running BN)": ("running", None),
             "tl (frozen conv+BN)": ("running", frozen)}
    per_mode, naive_total, engine_total, worst = {}, 0.0, 0.0, 0.0
    for label, (bn, trainable) in modes.items():
        args = (pretrained, calibrations, evaluations, steps, lr, bn, trainable)
        worst = max(worst, max_metric_diff(engine_meta_test(*args), naive_meta_test(*args)))
        t = alternate({"naive": lambda: naive_meta_test(*args), "engine": lambda: engine_meta_test(*args)},
                      repeats, warmup=0)
        naive_total += t["naive"]
        engine_total += t["engine"]
        per_mode[label] = {"naive_s": round(t["naive"], 3), "engine_s": round(t["engine"], 3),
                           "speedup": round(t["naive"] / t["engine"], 2)}
    finetunes = sets * len(steps) * len(modes)
    return {"sets": sets, "calibration_windows": n_cal, "evaluation_windows": n_eval, "steps": steps,
            "engine_finetunes_per_s": round(finetunes / engine_total, 2),
            "naive_finetunes_per_s": round(finetunes / naive_total, 2),
            "speedup": round(naive_total / engine_total, 2), "per_mode": per_mode,
            "max_metric_diff": float(f"{worst:.3g}")}


def bench_unit_costs(cfg: ModelConfig, sizes: dict, repeats: int) -> dict:
    """Unit costs for the paper estimate: supervised samples/s, fine-tune window-steps/s,
    evaluation window-predictions/s."""
    g = torch.Generator().manual_seed(2)
    params = model.init_params(cfg, g)
    buffers = model.init_buffers(cfg)
    lw = LossWeights()
    batch = sizes["batch"]
    x, y = random_windows((batch,), g, cfg), random_labels((batch,), g, cfg)
    theta = {k: v.clone().requires_grad_(True) for k, v in params.items()}
    opt = torch.optim.Adam(theta.values(), lr=1e-4)

    def reference_step():
        opt.zero_grad(set_to_none=True)
        model.loss(theta, buffers, x, y, lw, "batch").backward()
        opt.step()

    def fused_step():
        opt.zero_grad(set_to_none=True)
        _, grads = fused.loss_and_grad(theta, buffers, x, y, lw, "batch")
        for k, p in theta.items():
            p.grad = grads[k]
        opt.step()

    t = alternate({"reference": reference_step, "fused": fused_step}, repeats * 4)
    out = {"pretrain_samples_per_s": round(batch / t["fused"], 1),
           "pretrain_reference_samples_per_s": round(batch / t["reference"], 1)}

    pretrained, calibrations, evaluations = meta_test_sets(cfg, sizes["sets"], sizes["n_cal"], sizes["n_eval"])
    frozen = [k for k in pretrained.params if k not in FEATURE_EXTRACTOR_FROZEN]
    steps = sizes["steps"]
    for label, bn, trainable in (("calibration", "calibration", None), ("running", "running", None),
                                 ("frozen", "running", frozen)):
        tt = alternate({"ft": lambda: finetune_many(pretrained, calibrations, steps, 1e-3, bn=bn, trainable=trainable)},
                       repeats)["ft"]
        out[f"finetune_window_steps_per_s_{label}"] = round(sizes["sets"] * sizes["n_cal"] * steps / tt, 1)
    run = finetune_many(pretrained, calibrations[:1], steps, 1e-3, bn="calibration")[0]
    xe = evaluations[0][0]
    te = alternate({"eval": lambda: predict_many(run, xe)}, repeats)["eval"]
    out["evaluation_window_predictions_per_s"] = round(len(run) * len(xe) / te, 1)
    te1 = alternate({"eval": lambda: predict_many(run[:1], xe)}, repeats)["eval"]
    out["evaluation_windows_per_s_single"] = round(len(xe) / te1, 1)
    tr = alternate({"eval": lambda: run[0].reference(xe)}, repeats)["eval"]
    out["evaluation_windows_per_s_reference"] = round(len(xe) / tr, 1)
    return out


def in_bf16(fn: Callable[[], object]) -> Callable[[], object]:
    def run():
        with precision.scope("bf16"):
            return fn()
    return run


def bench_precision(cfg: ModelConfig, meta: dict, test: dict, units: dict, repeats: int) -> dict:
    """--precision bf16 against fp32, the same engine calls side by side: speed, and how far the
    meta-gradient and the meta-test metrics move (the end-to-end metric change is measured on the
    quick suite by bench_suites)."""
    g = torch.Generator().manual_seed(0)
    params, buffers = model.init_params(cfg, g), model.init_buffers(cfg)
    B, n, m = meta["B"], meta["n"], meta["m"]
    tasks = engine.TaskBatch(random_windows((B, n), g, cfg), random_labels((B, n), g, cfg),
                             random_windows((B, m), g, cfg), random_labels((B, m), g, cfg))
    out: dict = {"native_bf16": precision.native_bf16()}
    for name, first_order in (("second_order", False), ("first_order", True)):
        cfg_meta = engine.MetaConfig(inner_lr=0.01, first_order=first_order, fused=True)
        fn = lambda: engine.meta_loss_and_grad(params, buffers, tasks, cfg_meta)  # noqa: E731
        t = alternate({"fp32": fn, "bf16": in_bf16(fn)}, meta["repeats"])
        out[f"meta_train_{name}"] = {"fp32_tasks_per_s": round(B / t["fp32"], 1),
                                     "bf16_tasks_per_s": round(B / t["bf16"], 1),
                                     "speedup": round(t["fp32"] / t["bf16"], 2),
                                     "max_rel_grad_diff": float(f"{grad_diff(in_bf16(fn)()[1], fn()[1]):.3g}")}
    x, y = random_windows((units["batch"],), g, cfg), random_labels((units["batch"],), g, cfg)
    sup = lambda: fused.loss_and_grad(params, buffers, x, y, LossWeights(), "batch")  # noqa: E731
    t = alternate({"fp32": sup, "bf16": in_bf16(sup)}, repeats * 4)
    out["pretrain"] = {"fp32_samples_per_s": round(units["batch"] / t["fp32"], 1),
                       "bf16_samples_per_s": round(units["batch"] / t["bf16"], 1),
                       "speedup": round(t["fp32"] / t["bf16"], 2)}
    pretrained, calibrations, evaluations = meta_test_sets(cfg, test["sets"], test["n_cal"], test["n_eval"])
    args = (pretrained, calibrations, evaluations, test["steps"], 1e-3, "calibration", None)
    fn = lambda: engine_meta_test(*args)  # noqa: E731
    t = alternate({"fp32": fn, "bf16": in_bf16(fn)}, test["repeats"], warmup=1)
    finetunes = test["sets"] * len(test["steps"])
    out["meta_test"] = {"fp32_finetunes_per_s": round(finetunes / t["fp32"], 2),
                        "bf16_finetunes_per_s": round(finetunes / t["bf16"], 2),
                        "speedup": round(t["fp32"] / t["bf16"], 2),
                        "max_metric_diff": float(f"{max_metric_diff(in_bf16(fn)(), fn()):.3g}"),
                        "note": "random windows and an untrained model: metric moves of a model near its"
                                " decision boundaries; the quick-suite row is the realistic effect"}
    return out


def bench_meta_step(repeats: int, smoke: bool) -> dict:
    """Real meta-training steps (sampling from a recording, fused meta-gradient, Adam) on the
    quick suite's data: tasks/s as training runs them."""
    from fewshotgait.data.datasets import load_data
    from fewshotgait.data.windows import WindowedData
    from fewshotgait.training import MAML_DEFAULTS, task_batch

    dataset = load_data(None, simulator_overrides={"subjects": 3, "treadmill_seconds": 20.0,
                                                   "treadmill_trials_per_condition": 1, "stair_trials": 2})
    window = 50 if smoke else 100
    data = WindowedData(dataset, window)
    cfg = ModelConfig(channels=len(dataset.channels), window=window, **({"conv_filters": 8, "feature_dim": 32,
                                                                           "head_hidden": 16} if smoke else {}))
    s = MAML_DEFAULTS
    B, n, m = (8, 20, 30) if smoke else (s["meta_batch"], s["n_support"], s["n_query"])
    rng = np.random.default_rng(0)
    out = {}
    for name, first_order in (("second_order", False), ("first_order", True)):
        learner = engine.MetaLearner(model.init_params(cfg, torch.Generator().manual_seed(0)), model.init_buffers(cfg),
                                     engine.MetaConfig(inner_lr=s["inner_lr"], first_order=first_order, fused=True),
                                     meta_lr=s["meta_lr"])

        def step():
            chosen = [data.tasks[i] for i in rng.choice(len(data.tasks), size=B, replace=False)]
            learner.step(task_batch(data, chosen, n, m, rng))

        t = alternate({"step": step}, repeats)["step"]
        out[name] = round(B / t, 1)
    return out


# ---------------------------------------------------------------------------------------------
# Suites run as subprocesses (the CLI, end to end)
# ---------------------------------------------------------------------------------------------


def run_cli(args: list[str], timeout: float) -> tuple[float, subprocess.CompletedProcess]:
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "fewshotgait.cli", *args], capture_output=True, text=True,
                          timeout=timeout)
    if proc.returncode != 0:
        raise RuntimeError(f"fewshotgait {' '.join(args)} failed: {proc.stderr.strip()[-2000:]}")
    return time.perf_counter() - start, proc


def suite_summary(records: list[Record]) -> dict:
    """The tables' mean across subjects (tables.across_subjects), per (method, calibration seconds, steps)."""
    points: dict = {}
    for r in ok(records):
        points.setdefault((r["calibration_seconds"], r["steps"]), []).append(r)
    out: dict = {}
    for (seconds, steps), chosen in points.items():
        for metric in METRICS:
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


def bench_suites(smoke: bool, workdir: Path, timeout: float) -> dict:
    """The quick suite end to end (timed), then its adaptation and evaluation again at stride 1 and
    5 with the pre-training cached: the metric change of the stride and the time it saves."""
    from fewshotgait.harness.run_folder import RunFolder

    if smoke:
        suite = workdir / "smoke.toml"
        suite.write_text(SMOKE_SUITE)
        suite_arg = str(suite)
    else:
        suite_arg = "quick"
    first = workdir / "stride5"
    quick_s, _ = run_cli(["run", "--suite", suite_arg, "--out", str(first)], timeout)
    stride = {}
    for s in (1, 5):
        folder = workdir / f"cached-stride{s}"
        (folder / "artifacts").mkdir(parents=True)
        for artifact in (first / "artifacts").glob("*.pt"):
            shutil.copy(artifact, folder / "artifacts" / artifact.name)
        seconds, _ = run_cli(["run", "--suite", suite_arg, "--set", f"run.eval_stride={s}", "--out", str(folder)],
                             timeout)
        stride[s] = (seconds, suite_summary(RunFolder(folder).read_records()))
    # bf16 end to end, pre-training included: its speed and its whole effect on the metrics.
    try:
        bf16_s, _ = run_cli(["run", "--suite", suite_arg, "--precision", "bf16", "--out", str(workdir / "bf16")],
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


PROBE_SETTINGS = ["run.folds=['S01']", "run.repeats=1", "maml.meta_epochs=1", "fomaml.meta_epochs=1",
                  "supervised.max_epochs=1", "supervised.samples_per_epoch=2000"]


def peak_rss_mb() -> float:
    """This process's peak RSS: VmHWM (Linux), else ru_maxrss. (ru_maxrss of a child started by
    fork + exec also counts the parent's pages before the exec; VmHWM starts afresh at exec.)"""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return round(int(line.split()[1]) / 1024, 1)
    except OSError:  # pragma: no cover
        pass
    return round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)


def probe_main(out: str) -> dict:
    """The probe process (`python -m fewshotgait.bench.runner --probe OUT`): the paper suite's data and
    grid on one fold and one repeat, every method pre-trained (budgets cut) and its cell evaluated
    through the harness; pre-training and cells timed separately."""
    from fewshotgait.data.datasets import dataset_for
    from fewshotgait.harness.cells import Harness
    from fewshotgait.harness.config import resolve_run
    from fewshotgait.harness.registry import discover
    from fewshotgait.harness.run_folder import RunFolder

    started = time.perf_counter()
    registry = discover()
    config = resolve_run("paper", PROBE_SETTINGS, None, None, registry)
    dataset = dataset_for(config)
    folder = RunFolder(out)
    harness = Harness(config, registry, dataset, folder)
    folder.prepare(harness.manifest(harness.plan()), force=True)
    fold = harness.folds[0]
    pretrain_s, cells_s, records = 0.0, {}, 0
    for name in config["run"]["methods"]:
        method = registry[name].method
        t0 = time.perf_counter()
        pretrained = harness.pretrained(method, fold)
        t1 = time.perf_counter()
        records += len(harness.evaluate_cell(method, name, pretrained, fold, 0))
        pretrain_s += t1 - t0
        cells_s[name] = round(time.perf_counter() - t1, 2)
    return {"peak_rss_mb": peak_rss_mb(),
            "probe_s": round(time.perf_counter() - started, 1), "pretrain_s": round(pretrain_s, 1),
            "cells_s": cells_s, "cells_total_s": round(sum(cells_s.values()), 1), "records": records}


def bench_rss_probe(workdir: Path, timeout: float) -> dict:
    """Peak RSS of a paper-scale run, in a fresh process: the paper suite's data, all six methods,
    the full S1+S2+S3 grid of one fold and one repeat (training budgets cut: memory does not grow
    with epochs). Its cells' wall time (adaptation + evaluation through the harness, records
    included) is one fold-repeat of the paper suite."""
    proc = subprocess.run([sys.executable, "-m", "fewshotgait.bench.runner", "--probe", str(workdir / "paper-probe")],
                          capture_output=True, text=True, timeout=timeout)
    if proc.returncode != 0:
        raise RuntimeError(f"paper-scale probe failed: {proc.stderr.strip()[-2000:]}")
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    out["probe"] = "paper suite, " + ", ".join(PROBE_SETTINGS) + " (harness in a fresh process)"
    return out


# ---------------------------------------------------------------------------------------------
# The paper suite estimate
# ---------------------------------------------------------------------------------------------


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


# ---------------------------------------------------------------------------------------------
# Driver
# ---------------------------------------------------------------------------------------------


def run_bench(smoke: bool = False, suites: bool | None = None, probe: bool | None = None,
              log: Callable[[str], None] = lambda message: None, timeout: float = 1800) -> dict:
    """Every measurement; `suites` (quick suite + stride) and `probe` (paper-scale RSS) default to
    not smoke."""
    suites = (not smoke) if suites is None else suites
    probe = (not smoke) if probe is None else probe
    started = time.perf_counter()
    host = machine()
    result: dict = {"date": time.strftime("%Y-%m-%d"), "smoke": smoke, "torch": host["torch"],
                    "threads": host["torch_threads"], "cpu": host["cpu"] or "unknown", "cpu_count": host["cpu_count"],
                    "python": host["python"], "load_avg_start": load_avg()}
    if smoke:
        cfg = ModelConfig(window=16, conv_filters=5, kernel_size=5, feature_dim=10, head_hidden=8)
        meta = dict(B=4, n=10, m=12, repeats=2)
        test = dict(sets=2, n_cal=30, n_eval=50, steps=[0, 1, 2], repeats=1)
        units = {"batch": 50, "sets": 2, "n_cal": 30, "n_eval": 200, "steps": 2}
        gemm_n, reps = 256, 2
    else:
        cfg = ModelConfig()
        meta = dict(B=32, n=80, m=120, repeats=5)
        test = dict(sets=8, n_cal=350, n_eval=2000, steps=[0, 1, 2, 3, 4], repeats=2)
        units = {"batch": 200, "sets": 8, "n_cal": 350, "n_eval": 5000, "steps": 4}
        gemm_n, reps = 1024, 5
    log("GEMM throughput")
    gemm = gemm_gflops(gemm_n, reps)
    result["gemm_gflops"] = round(gemm, 1)
    result["gemm_gflops_model_shape"] = round(gemm_gflops(shape=(2560, 3072, 128) if not smoke else (64, 64, 64),
                                                          repeats=reps), 1)
    log("meta-training: engine vs per-task loop")
    result.update(bench_meta_train(cfg, meta["B"], meta["n"], meta["m"], meta["repeats"], gemm))
    log("meta-training steps as training runs them")
    result["meta_train"]["training_step_tasks_per_s"] = bench_meta_step(reps, smoke)
    log("meta-testing: engine vs naive")
    result["meta_test"] = bench_meta_test(cfg, test["sets"], test["n_cal"], test["n_eval"], test["steps"],
                                          test["repeats"])
    log("bf16 autocast vs fp32")
    result["bf16"] = bench_precision(cfg, meta, test, units, reps)
    log("unit costs")
    units_out = bench_unit_costs(cfg, units, reps)
    result["pretrain_samples_per_s"] = units_out.pop("pretrain_samples_per_s")
    result["pretrain_reference_samples_per_s"] = units_out.pop("pretrain_reference_samples_per_s")
    result["unit_costs"] = units_out
    with tempfile.TemporaryDirectory(prefix="fewshotgait-bench-") as tmp:
        work = Path(tmp)
        if suites:
            log("quick suite end to end, then eval_stride 1 vs 5")
            result.update(bench_suites(smoke, work, timeout))
        else:
            log("suites skipped")
            result.update(quick_suite_s=None, eval_stride=None, bf16_quick_suite=None)
        if probe:
            log("paper-scale peak RSS probe")
            result["peak_rss"] = bench_rss_probe(work, timeout)
            result["peak_rss_mb"] = result["peak_rss"]["peak_rss_mb"]
        else:
            result["peak_rss_mb"] = peak_rss_mb()
            result["peak_rss"] = {"peak_rss_mb": result["peak_rss_mb"], "probe": "this bench process (no probe)"}
    log("paper suite estimate")
    counts = paper_counts()
    mt = result["meta_train"]["training_step_tasks_per_s"]
    rates = {"meta_so": mt["second_order"], "meta_fo": mt["first_order"], "supervised": result["pretrain_samples_per_s"],
             "eval_single": units_out["evaluation_windows_per_s_single"],
             "eval_predictions": units_out["evaluation_window_predictions_per_s"],
             **{f"finetune_{k}": units_out[f"finetune_window_steps_per_s_{k}"] for k in ("calibration", "running", "frozen")}}
    estimate = paper_estimate(counts, rates)
    result["paper_suite"] = {"estimate": estimate, "counts": {k: v for k, v in counts.items() if k != "folds"},
                             "per_fold": counts["folds"][0], "folds": len(counts["folds"])}
    total = estimate["total_s"]
    if "cells_total_s" in result["peak_rss"]:
        # Cross-check with the harness itself: the probe's cells are one fold-repeat of the paper
        # suite's adaptation and evaluation, overheads (windows, metrics, records) included.
        repeats = resolve_repeats()
        measured = result["peak_rss"]["cells_total_s"] * len(counts["folds"]) * repeats
        training = total - estimate["finetune_s"] - estimate["evaluation_s"]
        result["paper_suite"]["estimate_with_measured_cells_s"] = round(training + measured, 1)
        result["paper_suite"]["measured_cells_s"] = round(measured, 1)
        total = max(total, training + measured)  # the stated estimate is the larger one
    result["paper_suite_estimate_s"] = round(total, 1)
    result["load_avg_end"] = load_avg()
    result["bench_s"] = round(time.perf_counter() - started, 1)
    result["targets"] = targets(result)
    return result


def targets(r: dict) -> dict:
    out = {}
    for order in ("second_order", "first_order"):
        v = r["meta_train"][order]["fraction_of_gemm"]
        out[f"meta_train_{order}_fraction_of_gemm"] = {"value": v, "target": f">= {TARGETS['fraction_of_gemm']}",
                                                        "met": v >= TARGETS["fraction_of_gemm"]}
    v = r["meta_test"]["speedup"]
    out["meta_test_speedup"] = {"value": v, "target": f">= {TARGETS['meta_test_speedup']}",
                                "met": v >= TARGETS["meta_test_speedup"]}
    if r.get("eval_stride"):
        e = r["eval_stride"]
        out["eval_stride_accuracy_pp"] = {"value": e["max_accuracy_change_pp"], "target": f"<= {TARGETS['eval_stride_pp']}",
                                          "met": e["max_accuracy_change_pp"] <= TARGETS["eval_stride_pp"]}
        out["eval_stride_incline_deg"] = {"value": e["max_incline_rmse_change_deg"],
                                          "target": f"<= {TARGETS['eval_stride_deg']}",
                                          "met": e["max_incline_rmse_change_deg"] <= TARGETS["eval_stride_deg"]}
    out["peak_rss_mb"] = {"value": r["peak_rss_mb"], "target": f"<= {TARGETS['peak_rss_mb']:.0f}",
                          "met": r["peak_rss_mb"] <= TARGETS["peak_rss_mb"]}
    out["paper_suite_estimate_s"] = {"value": r["paper_suite_estimate_s"], "target": f"<= {TARGETS['paper_suite_s']:.0f}",
                                     "met": r["paper_suite_estimate_s"] <= TARGETS["paper_suite_s"]}
    if r.get("quick_suite_s") is not None:
        out["quick_suite_s"] = {"value": r["quick_suite_s"], "target": f"<= {TARGETS['quick_suite_s']:.0f}",
                                "met": r["quick_suite_s"] <= TARGETS["quick_suite_s"]}
    return out


def print_bench(console, r: dict) -> None:
    from rich.table import Table

    title = (f"fewshotgait bench{' --smoke (tiny sizes: figures not meaningful)' if r['smoke'] else ''} - {r['date']},"
             f" {r['cpu']}, {r['threads']} threads, torch {r['torch']}, load {r['load_avg_start']} -> {r['load_avg_end']}")
    t = Table(title=title)
    for column in ("measure", "engine", "reference", "speedup", "note"):
        t.add_column(column)
    t.add_row("fp32 GEMM", f"{r['gemm_gflops']} GFLOP/s", f"{r['gemm_gflops_model_shape']} (model shape)", "", "1024^2")
    fl = r["flops_per_task"]
    for order in ("second_order", "first_order"):
        m = r["meta_train"][order]
        t.add_row(f"meta-train {order.replace('_', ' ')} (tasks/s)", str(m["engine_tasks_per_s"]), str(m["loop_tasks_per_s"]),
                  f"x{m['speedup']}", f"{m['fraction_of_gemm']:.0%} of GEMM at {fl[order] / 1e9:.2f} GFLOP/task;"
                  f" grad diff {m['max_rel_grad_diff']:.1e}")
    step = r["meta_train"]["training_step_tasks_per_s"]
    t.add_row("meta-train step incl. sampling + Adam", f"SO {step['second_order']} / FO {step['first_order']} tasks/s",
              "", "", f"meta-batch {r['meta_train']['meta_batch']}")
    mt = r["meta_test"]
    t.add_row("meta-test (fine-tunes/s)", str(mt["engine_finetunes_per_s"]), str(mt["naive_finetunes_per_s"]),
              f"x{mt['speedup']}", f"{mt['sets']} sets x {mt['calibration_windows']} cal / {mt['evaluation_windows']}"
              f" eval windows, steps {mt['steps']}; metric diff {mt['max_metric_diff']:.1e}")
    t.add_row("supervised pre-training (samples/s)", str(r["pretrain_samples_per_s"]),
              str(r["pretrain_reference_samples_per_s"]),
              f"x{r['pretrain_samples_per_s'] / r['pretrain_reference_samples_per_s']:.2f}", "batch 200 + Adam")
    u = r["unit_costs"]
    t.add_row("evaluation (windows/s)", str(u["evaluation_windows_per_s_single"]),
              str(u["evaluation_windows_per_s_reference"]),
              f"x{u['evaluation_windows_per_s_single'] / u['evaluation_windows_per_s_reference']:.2f}",
              f"{u['evaluation_window_predictions_per_s']} window-predictions/s scoring 5 step counts at once")
    if r.get("eval_stride"):
        e = r["eval_stride"]
        t.add_row("eval_stride 5 vs 1", f"{e['adapt_and_evaluate_s_stride5']} s", f"{e['adapt_and_evaluate_s_stride1']} s",
                  f"saves {e['saved_s']} s", f"max change {e['max_accuracy_change_pp']} pp, "
                  f"{e['max_incline_rmse_change_deg']} deg ({e['cells_compared']} cells)")
        t.add_row("quick suite end to end", f"{r['quick_suite_s']} s", "", "", "fewshotgait run --suite quick")
    p = r["bf16"]
    native = "native bf16 (AVX512-BF16/AMX)" if p["native_bf16"] else "bf16 emulated here: expect no gain"
    for order in ("second_order", "first_order"):
        m = p[f"meta_train_{order}"]
        t.add_row(f"bf16 meta-train {order.replace('_', ' ')} (tasks/s)", str(m["bf16_tasks_per_s"]),
                  f"{m['fp32_tasks_per_s']} (fp32)", f"x{m['speedup']}",
                  f"grad diff {m['max_rel_grad_diff']:.1e}; {native}")
    t.add_row("bf16 supervised step (samples/s)", str(p["pretrain"]["bf16_samples_per_s"]),
              f"{p['pretrain']['fp32_samples_per_s']} (fp32)", f"x{p['pretrain']['speedup']}", "gradient only")
    t.add_row("bf16 meta-test (fine-tunes/s)", str(p["meta_test"]["bf16_finetunes_per_s"]),
              f"{p['meta_test']['fp32_finetunes_per_s']} (fp32)", f"x{p['meta_test']['speedup']}",
              f"metric diff {p['meta_test']['max_metric_diff']:.1e} (random model and windows)")
    if r.get("bf16_quick_suite") and "error" in r["bf16_quick_suite"]:
        t.add_row("bf16 quick suite end to end", "[red]failed[/red]", "", "", r["bf16_quick_suite"]["error"][-200:])
    elif r.get("bf16_quick_suite"):
        q = r["bf16_quick_suite"]
        t.add_row("bf16 quick suite end to end", f"{q['bf16_s']} s", f"{q['fp32_s']} s (fp32)", f"x{q['speedup']}",
                  f"metric change max {q['max_accuracy_change_pp']} pp (mean {q['mean_accuracy_change_pp']}),"
                  f" {q['max_incline_rmse_change_deg']} deg ({q['cells_compared']} cells)")
    t.add_row("peak RSS", f"{r['peak_rss_mb']} MB", "", "", r["peak_rss"]["probe"][:90])
    est = r["paper_suite"]["estimate"]
    note = ", ".join(f"{k.removesuffix('_s')} {v / 60:.0f} min" for k, v in est.items() if k != "total_s")
    if "measured_cells_s" in r["paper_suite"]:
        note += f"; adaptation + evaluation through the harness (probe x folds x repeats) {r['paper_suite']['measured_cells_s'] / 60:.0f} min"
    t.add_row("paper suite estimate", f"{r['paper_suite_estimate_s'] / 3600:.2f} h", "", "", note)
    console.print(t)
    tt = Table(title="Targets (README, Performance)")
    for column in ("target", "value", "required", "met"):
        tt.add_column(column)
    for name, v in r["targets"].items():
        tt.add_row(name, str(v["value"]), v["target"], "[green]yes[/green]" if v["met"] else "[red]no[/red]")
    console.print(tt)
    load = (r["load_avg_start"] or [0])[0]  # 1-minute load before the bench added its own
    if load > 0.5 * (r["cpu_count"] or 1):
        console.print(f"[yellow]note[/yellow]: 1-minute load average {load} on {r['cpu_count']} cores when the bench"
                      " started: other processes shared the CPU, so absolute figures are low (the per-task loop"
                      " suffers most: its many small parallel regions stall when a core is taken).")


def command(console, smoke: bool = False, json_path: str | None = None, threads: int | None = None,
            suites: bool | None = None, probe: bool | None = None) -> dict:
    """`fewshotgait bench`: run, print the tables, write --json."""
    if threads is not None:
        torch.set_num_threads(threads)
    r = run_bench(smoke, suites=suites, probe=probe,
                  log=lambda message: print(f"bench: {message}", file=sys.stderr, flush=True))
    print_bench(console, r)
    if json_path:
        from fewshotgait.util.atomic import atomic_write_text

        atomic_write_text(Path(json_path), json.dumps(r, indent=2) + "\n")
        console.print(f"wrote {json_path}")
    return r


def main(argv=None) -> int:  # pragma: no cover - `python -m fewshotgait.bench.runner`
    import argparse

    parser = argparse.ArgumentParser()
    parser.add_argument("--smoke", action="store_true")
    parser.add_argument("--json")
    parser.add_argument("--probe", metavar="OUT", help="run the paper-scale probe into OUT, print its JSON")
    args = parser.parse_args(argv)
    if args.probe:
        print(json.dumps(probe_main(args.probe)))
        return 0
    r = run_bench(args.smoke, log=lambda m: print(m, file=sys.stderr))
    if args.json:
        Path(args.json).write_text(json.dumps(r, indent=2) + "\n")
    print(json.dumps(r, indent=2))
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
