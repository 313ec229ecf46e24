"""Deployment cost of an adapted model: what a wearable controller pays, apart from the metrics.

Measured once per cell (fold x method x repeat), on that cell's first calibration set and the
predictor it ends with, so a run does not get slower per grid point:

- finetune_step_s: wall time of one fine-tuning step on the calibration set, the median over
  FINETUNE_REPEATS of (adapt with 1 step) - (adapt with 0 steps), so the fixed cost of setting
  up an adaptation (copies, BatchNorm statistics) is not counted as a step. None for a method
  that never fine-tunes (DE).
- latency_ms: one window's estimate at batch 1 on the CPU through the method's own Predictor,
  the median of LATENCY_CALLS calls after LATENCY_WARMUP unmeasured ones (a built-in Predictor
  adapted on a GPU is copied to the CPU first: a controller's latency is the CPU's).
- parameters / model_bytes: the trainable parameter count, and the bytes of every tensor the
  predictor holds (parameters, buffers, fixed BatchNorm statistics) at their stored dtype.

Timings depend on the machine and its load (the records' timing block says so by living apart
from the metrics); the counts do not. The per-method summary of these blocks, and its tables, are
fewshotgait.report.deployment.
"""
from __future__ import annotations

import statistics
import time

import torch

FINETUNE_REPEATS = 3
LATENCY_WARMUP = 5
LATENCY_CALLS = 50
FIELDS = ("finetune_step_s", "latency_ms", "parameters", "model_bytes")


def _tensors(obj) -> list[torch.Tensor]:
    if isinstance(obj, torch.Tensor):
        return [obj]
    if isinstance(obj, dict):
        return [t for v in obj.values() for t in _tensors(v)]
    if isinstance(obj, (tuple, list)):
        return [t for v in obj for t in _tensors(v)]
    return []


def model_size(predictor) -> tuple[int | None, int | None]:
    """(trainable parameter count, bytes of all its tensors); (None, None) for a predictor whose
    tensors are not reachable (a plugin's own class without `params`)."""
    params = getattr(predictor, "params", None)
    if not isinstance(params, dict):
        return None, None
    held = _tensors(params) + _tensors(getattr(predictor, "buffers", {})) + _tensors(getattr(predictor, "bn_stats", None))
    return (sum(int(t.numel()) for t in _tensors(params)),
            sum(int(t.numel()) * t.element_size() for t in held))


def _wait(like) -> None:
    if isinstance(like, torch.Tensor) and like.device.type == "cuda":  # GPU kernels run asynchronously: finish them before the clock is read
        torch.cuda.synchronize(like.device)


def on_cpu(predictor, window: torch.Tensor):
    """(predictor, window) on the CPU: a built-in Predictor is copied there; another class stays."""
    from fewshotgait.training import Predictor

    if type(predictor) is not Predictor or window.device.type == "cpu":
        return predictor, window
    stats = predictor.bn_stats if isinstance(predictor.bn_stats, str) else tuple(t.cpu() for t in predictor.bn_stats)
    return Predictor({k: v.cpu() for k, v in predictor.params.items()},
                     {k: v.cpu() for k, v in predictor.buffers.items()}, stats), window.cpu()


def finetune_step_seconds(method, pretrained, calibration, lr: float, seed: int, finetuning) -> float | None:
    from fewshotgait.training import adapt_sets

    if not method.fine_tunes:
        return None
    one, zero = [], []
    for _ in range(FINETUNE_REPEATS):
        started = time.perf_counter()
        adapt_sets(method, pretrained, [calibration], 0, lr, seed, finetuning)
        _wait(getattr(calibration, "x", None))
        zero.append(time.perf_counter() - started)
        started = time.perf_counter()
        adapt_sets(method, pretrained, [calibration], 1, lr, seed, finetuning)
        _wait(getattr(calibration, "x", None))
        one.append(time.perf_counter() - started)
    return max(0.0, statistics.median(one) - statistics.median(zero))


def latency_ms(predictor, window: torch.Tensor) -> float:
    """Median wall time of predictor(window) for one (1, C, k) window, in milliseconds."""
    predictor, window = on_cpu(predictor, window[:1].contiguous())
    times = []
    with torch.no_grad():
        for i in range(LATENCY_WARMUP + LATENCY_CALLS):
            started = time.perf_counter()
            predictor(window)
            _wait(window)  # a plugin's predictor that stayed on the GPU
            if i >= LATENCY_WARMUP:
                times.append(time.perf_counter() - started)
    return 1000.0 * statistics.median(times)


def measure(method, pretrained, calibration, predictor, lr: float, seed: int, finetuning) -> dict:
    """The deployment block of one cell's records (see the module docstring); `finetuning` is the
    run's fine-tuning protocol (method.FineTuning), so a step is the step the run takes."""
    parameters, size = model_size(predictor)
    step = finetune_step_seconds(method, pretrained, calibration, lr, seed, finetuning)
    return {"finetune_step_s": None if step is None else round(step, 6),
            "latency_ms": round(latency_ms(predictor, calibration.x), 4),
            "parameters": parameters, "model_bytes": size,
            "calibration_windows": int(len(calibration.x))}


def attach(harness, records: list[dict], method, name: str, pretrained, fold, repeat: int) -> list[dict]:
    """Measure one cell into every record's timing block (`timing.deployment`): its predictor
    after the grid's largest step count on the calibration set of the S3 point. Failed cells
    (one record without timing) are returned as they are."""
    if not records or records[0].get("status") == "failed":
        return records
    from fewshotgait.harness.seeds import derive_seed
    from fewshotgait.training import adapt_sets

    steps = max(harness.config.grid.steps)
    lr = harness.lr_of(name, method)
    seed = derive_seed(harness.seed, fold.held_out, name, repeat, "deployment")  # the package's one seed scheme
    calibration = harness.calibration_at(fold, repeat, harness.config.report.s3_calibration_seconds)
    finetuning = harness.finetuning(name, seed)
    with harness.compute_scope():
        predictor = adapt_sets(method, pretrained, [calibration], steps, lr, seed, finetuning)[0][steps]
        block = measure(method, pretrained, calibration, predictor, lr, seed, finetuning)
    for record in records:
        record.setdefault("timing", {})["deployment"] = block
    return records
