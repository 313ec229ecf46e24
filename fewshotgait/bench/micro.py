"""The engine's micro-benchmarks for `fewshotgait bench`: meta-training (engine vs the per-task
loop), meta-training steps as training runs them, meta-testing (engine vs naive), the unit costs the
paper estimate divides by, and bf16 against fp32. The references are fewshotgait.bench.naive.

Every timing is a median over repeats, the reference and the engine alternating in one process so
that a load change on a shared machine hits both.

The device (`bench --device`) is DEVICE, set by use_device: inputs and models are drawn on the CPU,
as a run draws them, and moved there; on CUDA every timed call ends with a synchronize.
"""
from __future__ import annotations

import statistics
import time
from collections.abc import Callable

import numpy as np
import torch

from fewshotgait import model
from fewshotgait.bench.naive import grad_diff, loop_meta_grad, max_metric_diff, naive_meta_test
from fewshotgait.engine import fused, precision
from fewshotgait.engine import metagrad as engine
from fewshotgait.results.metrics import point_metrics
from fewshotgait.training import Calibration, Pretrained, predict_many
from fewshotgait.model import FEATURE_EXTRACTOR_FROZEN, Labels, LossWeights, ModelConfig
from fewshotgait.training import finetune_many

DEVICE = torch.device("cpu")


def use_device(name: str) -> None:
    """Where the micro-benchmarks compute from now on ("cpu" or "cuda")."""
    global DEVICE
    DEVICE = torch.device(name)


def _sync() -> None:
    if DEVICE.type == "cuda":  # kernels run asynchronously: wait for them before reading the clock
        torch.cuda.synchronize()


def engine_meta_test(pretrained: Pretrained, calibrations, evaluations, steps, lr, bn, trainable=None):
    """The same metrics as naive_meta_test: one batched fine-tuning of all sets to max(steps) steps,
    every step count scored from it in one pass over the windows."""
    runs = finetune_many(pretrained, calibrations, max(steps), lr, bn=bn, trainable=trainable)
    out = []
    for run, (x, y) in zip(runs, evaluations):
        outputs = predict_many([run[k] for k in steps], x)
        out.append({k: point_metrics(o, y) for k, o in zip(steps, outputs)})
    return out


def alternate(fns: dict[str, Callable[[], object]], repeats: int, warmup: int = 1) -> dict[str, float]:
    """Median seconds of each function, calls interleaved (a, b, a, b, ...) after warm-up."""
    for _ in range(warmup):
        for fn in fns.values():
            fn()
    times = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            _sync()
            start = time.perf_counter()
            fn()
            _sync()
            times[name].append(time.perf_counter() - start)
    return {name: statistics.median(ts) for name, ts in times.items()}


def gemm_gflops(n: int = 1024, repeats: int = 5, shape: tuple[int, int, int] | None = None,
                warmup_s: float = 1.0) -> float:
    """fp32 GEMM throughput (median) for (m x k) @ (k x n); square n x n by default, after `warmup_s`
    seconds of the same products untimed."""
    m, k, nn = shape or (n, n, n)
    a, b = torch.randn(m, k, device=DEVICE), torch.randn(k, nn, device=DEVICE)
    inner = max(1, int(2e9 // (2 * m * k * nn)))  # ~2 GFLOP per timed sample

    def run():
        for _ in range(inner):
            a @ b

    # A warm-up of seconds, not of one call: on a quiet 2-core EPYC the first reading of a bench
    # (one call of warm-up, ~20 ms) came out 13% below the last (104 against 119 GFLOP/s, 2026-12-24),
    # and the drift check then called a quiet run busy. The cores' clocks and the pages of a, b and
    # the result settle within a second.
    start = time.perf_counter()
    while time.perf_counter() - start < warmup_s:
        run()
        _sync()
    t = alternate({"gemm": run}, repeats)["gemm"]
    return 2 * m * k * nn * inner / t / 1e9


def count_flops(fn: Callable[[], object]) -> int:
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        fn()
    return int(counter.get_total_flops())


def random_labels(shape, g, cfg: ModelConfig, dtype=torch.float32) -> Labels:
    return Labels(torch.randint(0, cfg.n_modes, shape, generator=g).to(DEVICE),
                  torch.randint(0, cfg.n_phases, shape, generator=g).to(DEVICE),
                  (10 * torch.randn(shape, generator=g, dtype=torch.float64)).to(dtype=dtype, device=DEVICE))


def random_windows(shape, g, cfg: ModelConfig, dtype=torch.float32):
    return torch.randn(*shape, cfg.channels, cfg.window, generator=g, dtype=torch.float64).to(dtype=dtype, device=DEVICE)


def bench_meta_train(cfg: ModelConfig, B: int, n: int, m: int, repeats: int, gemm: float,
                     readings: dict | None = None) -> dict:
    """The one-step meta-gradient of a meta-batch, engine against the per-task loop, at the suite's
    readings (bench.configuration.suite_readings: query_bn, alpha; the engine's defaults without).

    Three timings: the loop and the engine interleaved (a load change hits both), and the engine
    alone, as meta-training calls it; the loop between two engine calls evicts its working set from
    the caches, so the interleaved engine figure is the lower. The FLOPs: the engine's own (counted
    by FlopCounterMode, equal to flops.meta_task_flops) and the model's (flops.model_meta_task_flops,
    the per-task loop's: the fixed count)."""
    g = torch.Generator().manual_seed(0)
    params = model.init_params(cfg, g, device=DEVICE)
    buffers = model.init_buffers(cfg, device=DEVICE)
    tasks = engine.TaskBatch(random_windows((B, n), g, cfg), random_labels((B, n), g, cfg),
                             random_windows((B, m), g, cfg), random_labels((B, m), g, cfg))
    one = engine.TaskBatch(*(torch.utils._pytree.tree_map(lambda t: t[:1], f) for f in tasks))
    out = {"meta_batch": B, "n_support": n, "n_query": m}
    flops_out = {}
    for name, first_order in (("second_order", False), ("first_order", True)):
        meta = (readings["fomaml" if first_order else "maml"]["meta"] if readings
                else engine.MetaConfig(inner_lr=0.01, first_order=first_order, fused=True))
        loop_cfg = engine.MetaConfig(**{**meta.__dict__, "fused": False})
        reference = lambda: engine.meta_loss_and_grad(params, buffers, tasks, loop_cfg)  # noqa: E731
        fast = lambda: engine.meta_loss_and_grad(params, buffers, tasks, meta)  # noqa: E731
        t = alternate({"loop": reference, "engine": fast}, repeats)
        alone = alternate({"engine": fast}, repeats)["engine"]
        model_flops = count_flops(lambda: engine.meta_loss_and_grad(params, buffers, one, loop_cfg))
        engine_flops = count_flops(fast) / B
        flops_out[name] = model_flops
        flops_out[f"engine_{name}"] = int(engine_flops)
        engine_rate, loop_rate, alone_rate = B / t["engine"], B / t["loop"], B / alone
        out[name] = {
            "inner_lr": meta.inner_lr, "query_bn": meta.query_bn,
            "engine_tasks_per_s": round(engine_rate, 1), "loop_tasks_per_s": round(loop_rate, 1),
            "engine_alone_tasks_per_s": round(alone_rate, 1),
            "speedup": round(engine_rate / loop_rate, 2),
            # The model's FLOPs per task (the fixed count) at the engine's rate, over GEMM.
            "fraction_of_gemm": round(engine_rate * model_flops / 1e9 / gemm, 3),
            "loop_fraction_of_gemm": round(loop_rate * model_flops / 1e9 / gemm, 3),
            # What the engine itself executes (fewer FLOPs: the folded first layer).
            "engine_own_flops_fraction_of_gemm": round(engine_rate * engine_flops / 1e9 / gemm, 3),
            "alone_own_flops_fraction_of_gemm": round(alone_rate * engine_flops / 1e9 / gemm, 3),
            "alone_model_flops_fraction_of_gemm": round(alone_rate * model_flops / 1e9 / gemm, 3),
            "max_rel_grad_diff": check_meta_grad(params, buffers, tasks, meta.inner_lr, first_order,
                                                 query_bn=meta.query_bn),
        }
    return {"flops_per_task": flops_out, "meta_train": out}


def check_meta_grad(params, buffers, tasks, lr: float, first_order: bool, n_tasks: int = 8,
                    query_bn: str = "own") -> float:
    """Engine vs loop on the first tasks in float64, max |diff| / max |grad|. (In float32 two correct
    implementations can differ where a ReLU input is within rounding of 0 - the gradient jumps
    there - so exactness is checked in float64.)"""
    d64 = lambda t: t.double() if t.is_floating_point() else t  # noqa: E731
    p = {k: d64(v) for k, v in params.items()}
    b = {k: d64(v) for k, v in buffers.items()}
    sub = engine.TaskBatch(*(torch.utils._pytree.tree_map(lambda t: d64(t[:n_tasks]), f) for f in tasks))
    meta = engine.MetaConfig(inner_lr=lr, first_order=first_order, fused=True, query_bn=query_bn)
    got = engine.meta_loss_and_grad(p, b, sub, meta)[1]
    return float(f"{grad_diff(got, loop_meta_grad(p, b, sub, lr, first_order, query_bn=query_bn)[1]):.3g}")


def inner_loop_cases(params, lr: float) -> dict[str, dict]:
    """The inner loops the fused N-step path serves, as meta_loss_and_grad arguments: MAML with 1 and 4
    steps (second order), FOMAML with 4, ANIL's heads-only step (4 steps), Meta-SGD's per-element step
    sizes (1 step) and LSLR's per-layer, per-step step sizes (4 steps)."""
    heads = [k for k in params if k in fused.HEAD_NAMES]
    return {
        "MAML, 1 inner step": {"cfg": engine.MetaConfig(inner_lr=lr, inner_steps=1)},
        "MAML, 4 inner steps": {"cfg": engine.MetaConfig(inner_lr=lr, inner_steps=4)},
        "FOMAML, 4 inner steps": {"cfg": engine.MetaConfig(inner_lr=lr, inner_steps=4, first_order=True)},
        "heads only (ANIL), 4 steps": {"cfg": engine.MetaConfig(inner_lr=lr, inner_steps=4), "trainable": heads},
        "per-element step sizes (Meta-SGD), 1 step": {
            "cfg": engine.MetaConfig(), "step_sizes": [{k: torch.full_like(v, lr) for k, v in params.items()}]},
        "per-layer step sizes (LSLR), 4 steps": {
            "cfg": engine.MetaConfig(),
            "step_sizes": [{k: torch.tensor(lr * (1 + 0.1 * j), device=v.device) for k, v in params.items()}
                           for j in range(4)]},
    }


def _with_path(case: dict, fused_path: bool) -> dict:
    return {**case, "cfg": engine.MetaConfig(**{**case["cfg"].__dict__, "fused": fused_path})}


def bench_inner_loops(cfg: ModelConfig, B: int, n: int, m: int, repeats: int, lr: float = 0.01) -> dict:
    """tasks/s of the fused meta-gradient against the per-task autograd loop for each inner_loop_cases
    entry, and their largest relative difference in float64 on the first tasks (every parameter's
    meta-gradient and every step size's)."""
    g = torch.Generator().manual_seed(0)
    params = model.init_params(cfg, g, device=DEVICE)
    buffers = model.init_buffers(cfg, device=DEVICE)
    tasks = engine.TaskBatch(random_windows((B, n), g, cfg), random_labels((B, n), g, cfg),
                             random_windows((B, m), g, cfg), random_labels((B, m), g, cfg))
    out = {}
    for label, case in inner_loop_cases(params, lr).items():
        def run(fused_path, p=params, b=buffers, t=tasks, case=case):
            kw = _with_path(case, fused_path)
            return engine.meta_loss_and_grad(p, b, t, kw.pop("cfg"), **kw)

        times = alternate({"loop": lambda: run(False), "engine": lambda: run(True)}, repeats)
        out[label] = {"engine_tasks_per_s": round(B / times["engine"], 1), "loop_tasks_per_s": round(B / times["loop"], 1),
                      "speedup": round(times["loop"] / times["engine"], 2),
                      "max_rel_grad_diff": check_inner_loop(params, buffers, tasks, case)}
    return out


def check_inner_loop(params, buffers, tasks, case: dict, n_tasks: int = 4) -> float:
    """Fused against the per-task loop in float64 (as check_meta_grad): max over the parameters'
    meta-gradients and each step's step-size gradients of max |diff| / max |reference|."""
    d64 = lambda t: t.double() if t.is_floating_point() else t  # noqa: E731
    p = {k: d64(v) for k, v in params.items()}
    b = {k: d64(v) for k, v in buffers.items()}
    sub = engine.TaskBatch(*(torch.utils._pytree.tree_map(lambda t: d64(t[:n_tasks]), f) for f in tasks))
    case = {**case, **({"step_sizes": [{k: d64(v) for k, v in s.items()} for s in case["step_sizes"]]}
                       if "step_sizes" in case else {})}
    results = []
    for fused_path in (True, False):
        kw = _with_path(case, fused_path)
        results.append(engine.meta_loss_and_grad(p, b, sub, kw.pop("cfg"), **kw))
    got, want = results
    diff = grad_diff(got[1], want[1])
    for a, r in zip(got[2:3], want[2:3]):  # step-size gradients, where there are step sizes
        diff = max([diff] + [grad_diff(x, y) for x, y in zip(a, r)])
    return float(f"{diff:.3g}")


def meta_test_sets(cfg: ModelConfig, sets: int, n_cal: int, n_eval: int, seed: int = 1):
    g = torch.Generator().manual_seed(seed)
    params = model.init_params(cfg, g, device=DEVICE)
    buffers = model.init_buffers(cfg, device=DEVICE)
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
    params = model.init_params(cfg, g, device=DEVICE)
    buffers = model.init_buffers(cfg, device=DEVICE)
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
        with precision.scope("bf16", DEVICE.type):
            return fn()
    return run


def bench_precision(cfg: ModelConfig, meta: dict, test: dict, units: dict, repeats: int) -> dict:
    """--precision bf16 against fp32, the same engine calls side by side: speed, and how far the
    meta-gradient and the meta-test metrics move (the end-to-end metric change is measured on the
    quick suite by bench_suites)."""
    g = torch.Generator().manual_seed(0)
    params, buffers = model.init_params(cfg, g, device=DEVICE), model.init_buffers(cfg, device=DEVICE)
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


CHUNKS = 2  # meta-batches per timed outer update of bench_meta_step


def bench_meta_step(repeats: int, smoke: bool, readings: dict | None = None) -> dict:
    """Meta-training as training.meta.meta_train runs it, at the suite's readings, in tasks/s: CHUNKS
    full chunks of meta_batch tasks of the quick suite's data (its tasks in order, cycled: the suite's
    chunks are full but for an epoch's last), support sets drawn as the suite draws them, the fused
    meta-gradient and the outer update (one SGD step on the summed gradient under "algorithm1", as
    the suite takes it once per epoch of 10 chunks; Adam per chunk under "adam")."""
    from fewshotgait.data.datasets import load_data
    from fewshotgait.data.windows import WindowedData
    from fewshotgait.training import MetaSettings, task_batch

    dataset = load_data(None, simulator={"subjects": 3, "treadmill_seconds": 20.0,
                                                   "treadmill_trials_per_condition": 1, "stair_trials": 2})
    window = 50 if smoke else 100
    data = WindowedData(dataset, window, DEVICE)
    cfg = ModelConfig(channels=len(dataset.channels), window=window, **({"conv_filters": 8, "feature_dim": 32,
                                                                           "head_hidden": 16} if smoke else {}))
    rng = np.random.default_rng(0)
    out = {}
    for name, first_order in (("second_order", False), ("first_order", True)):
        if readings:
            r = readings["fomaml" if first_order else "maml"]
            meta, outer, support, meta_lr = r["meta"], r["outer"], r["support"], r["meta_lr"]
            B, n, m = r["meta_batch"], r["n_support"], r["n_query"]
        else:
            s = MetaSettings()
            meta = engine.MetaConfig(inner_lr=s.inner_lr, first_order=first_order, fused=True)
            outer, support, meta_lr, B, n, m = "adam", "random", s.meta_lr, s.meta_batch, s.n_support, s.n_query
        if smoke:
            B, n, m = 8, 20, 30
        learner = engine.MetaLearner(model.init_params(cfg, torch.Generator().manual_seed(0), device=DEVICE),
                                     model.init_buffers(cfg, device=DEVICE), meta, meta_lr=meta_lr, outer=outer)
        tasks = [data.tasks[i % len(data.tasks)] for i in range(CHUNKS * B)]

        def epoch():
            order = np.arange(len(tasks)) if outer == "algorithm1" else rng.permutation(len(tasks))
            batches = (task_batch(data, [tasks[i] for i in order[b:b + B]], n, m, rng, support)
                       for b in range(0, len(tasks), B))
            if outer == "algorithm1":
                learner.step_sum(batches)
            else:
                for batch in batches:
                    learner.step(batch)

        t = alternate({"epoch": epoch}, repeats)["epoch"]
        out[name] = round(len(tasks) / t, 1)
    return out
