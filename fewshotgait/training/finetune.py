"""The training procedures the built-in methods are made of: supervised pre-training, MAML
meta-training, random initialisation, and SGD fine-tuning into Predictors.

Methods stay a few lines each by composing these; a plugin may use them too.
"""
from __future__ import annotations

import dataclasses
from collections import Counter
from collections.abc import Collection

import numpy as np
import torch

from fewshotgait import model
from fewshotgait.data.windows import Task, WindowedData, contiguous_support_query, sample_support_query
from fewshotgait.engine import fused
from fewshotgait.engine import metagrad as engine
from fewshotgait.training.interface import Calibration, FineTuning, Predictor, PretrainContext, Pretrained
from fewshotgait.model import Labels, LossWeights

SUPERVISED_DEFAULTS = {
    "lr": 1e-3,  # Adam
    "batch_size": 200,  # the paper's
    "max_epochs": 30,
    # An epoch is this many random training windows: neighbouring windows share 99% of their
    # frames, so a full pass over ~3 M windows mostly repeats itself.
    "samples_per_epoch": 100_000,
    # Convergence rule: stop when the validation loss has not improved by min_delta for
    # `patience` epochs; keep the best epoch's parameters.
    "patience": 3,
    "min_delta": 1e-3,
    # Validation windows: the last share of every training trial (its own frames), training
    # subjects only.
    "validation_share": 0.15,
    "validation_windows": 5000,
    "bn_stat_windows": 20_000,  # windows for the deployment BatchNorm statistics
    "fused": True,  # gradients by fewshotgait.engine.fused (same values as autograd, faster)
}

#: finetune_many calls by the path they took: "fused" (fewshotgait.engine.fused) or "reference" (one
#: finetune_reference per set, where fused.supports refuses the parameters). The fallback is silent
#: by design; tests that compare the two paths read this, so that a fallback fails them instead of
#: comparing the reference with itself.
FINETUNE_PATHS: Counter[str] = Counter()

MAML_DEFAULTS = {
    "meta_epochs": 200,  # each iterates over all training tasks
    # "algorithm1": the paper's Algorithm 1 (line 9) and outer-loop equation, one plain gradient
    # step per meta-epoch at beta on the query losses summed over EVERY training task (meta_batch is
    # then only how many tasks are computed at once, a memory knob). "adam": Adam at beta on each
    # meta-batch of `meta_batch` tasks (several updates per epoch), this package's earlier default.
    "outer": "algorithm1",
    "meta_batch": 32,  # tasks per meta-update ("adam"), per gradient chunk ("algorithm1")
    "n_support": 80,  # the paper's n (Sec. IV)
    "n_query": 120,
    # "contiguous": the support set is one segment of n_support consecutive windows at a seeded
    # random place in the trial, and the query is drawn from the windows that share no frame with it:
    # what a deployed model is fine-tuned on (data.windows.calibration_split). "random": n_support +
    # n_query windows drawn at random from the whole trial.
    "support": "contiguous",
    # "support": the query is normalised with the support set's BatchNorm statistics at the adapted
    # parameters, as a deployed model (bn_stats = "calibration") normalises with its calibration
    # set's. "own": with the query's own batch statistics.
    "query_bn": "support",
    "inner_steps": 1,
    # What the inner step is: "finetune" follows [finetune] step (the paper uses the same losses and
    # weighting in meta-training and fine-tuning), or "mean", "sum", "minibatch" as FineTuning.step
    # ("minibatch": an epoch of mini-batches of finetune.batch_size support windows; with
    # batch_size >= n_support it is the mean rule).
    "inner_step": "finetune",
    # The paper tunes alpha and beta and reports neither. These come from inner folds: the step-rule
    # study's tuning under the `sum` rule (outer fold S01, validation subject S05, 4 probes of 8
    # meta-epochs; docs/results/2026-12-18-step-rule-study.md). Folders before them hold 0.01 and 1e-3.
    "inner_lr": 2.8e-6,  # alpha (per summed-loss step: 2.8e-6 x 80 = 2.2e-4 on the mean loss)
    "meta_lr": 7.9e-4,  # beta
    "batched": False,  # vmap over the meta-batch; no faster on CPU (docs/ENGINE_NOTES.md)
    # The folded first-layer engine (fewshotgait.engine.fused): same meta-gradient, several times
    # faster; false runs the per-task autograd loop (or vmap with batched = true).
    "fused": True,
    "bn_stat_windows": 20_000,
}
# FOMAML's alpha and beta, tuned on the same inner fold as MAML's (the step-rule study, `sum`).
FOMAML_DEFAULTS = {**MAML_DEFAULTS, "inner_lr": 4.7e-6, "meta_lr": 7.3e-4}
OUTERS = ("algorithm1", "adam")
SUPPORTS = ("contiguous", "random")
QUERY_BNS = ("support", "own")
INNER_STEPS = ("finetune", "mean", "sum", "minibatch")


def windows_and_labels(data: WindowedData, ends) -> tuple[torch.Tensor, Labels]:
    return data.inputs(ends), Labels(*data.labels(ends))


def population_stats(params, buffers, data: WindowedData, tasks: list[Task], count: int,
                     rng: np.random.Generator) -> dict:
    """Buffers with BatchNorm statistics over `count` random training windows (the deployment
    statistics of a pre-trained model: they exist before any new subject is seen)."""
    ends = np.concatenate([t.window_ends(data.window) for t in tasks])
    ends = rng.choice(ends, size=min(count, len(ends)), replace=False)
    chunks = (data.inputs(ends[i:i + 4096]) for i in range(0, len(ends), 4096))
    mean, var = model.population_bn_stats(params, buffers, chunks)
    return {**buffers, "bn_mean": mean, "bn_var": var}


def supervised_pretrain(ctx: PretrainContext, weights: LossWeights | None = None) -> Pretrained:
    """Adam on all training windows (batch 200) until the validation loss plateaus; the loss weights are
    the suite's (ctx.weights) unless given."""
    weights = ctx.weights if weights is None else weights
    s, data, rng = ctx.settings, ctx.data, ctx.rng()
    train_ends, val_ends = [], []
    for task in ctx.tasks:
        ends = task.window_ends(data.window)
        cut = int(len(ends) * (1 - s["validation_share"]))
        train_ends.append(ends[:max(cut - data.window, 1)])  # a k-frame gap keeps the sets frame-disjoint
        val_ends.append(ends[cut:])
    train_ends = np.concatenate(train_ends)
    val_ends = np.concatenate(val_ends)
    val_ends = rng.choice(val_ends, size=min(s["validation_windows"], len(val_ends)), replace=False)
    x_val, y_val = windows_and_labels(data, val_ends)

    params = {k: v.requires_grad_(True)
              for k, v in model.init_params(ctx.model, ctx.generator(), device=ctx.device).items()}
    optimizer = torch.optim.Adam(params.values(), lr=s["lr"])
    use_fused = s.get("fused", True) and fused.supports(params)
    best, best_loss, stale, history = None, float("inf"), 0, []
    batches = max(1, s["samples_per_epoch"] // s["batch_size"])
    for epoch in range(s["max_epochs"]):
        for b in range(batches):
            x, y = windows_and_labels(data, rng.choice(train_ends, size=s["batch_size"]))
            optimizer.zero_grad(set_to_none=True)
            if use_fused:  # the same gradient as autograd on model.loss, ~2.5x faster (fused.py)
                _, grads = fused.loss_and_grad(params, ctx.buffers, x, y, weights, "batch")
                for k, p in params.items():
                    p.grad = grads[k].to(p.dtype)  # bf16 under autocast (run.precision)
            else:
                model.loss(params, ctx.buffers, x, y, weights, "batch").backward()
            optimizer.step()
            ctx.progress("supervised", epoch * batches + b + 1, s["max_epochs"] * batches)
        with torch.no_grad():
            # Validation normalises with the training windows' statistics, as deployment will.
            buffers = population_stats(params, ctx.buffers, data, ctx.tasks, s["bn_stat_windows"], rng)
            val_loss = float(model.loss(params, buffers, x_val, y_val, weights, "running"))
        history.append(val_loss)
        if val_loss < best_loss - s["min_delta"]:
            best, best_loss, stale = {k: v.detach().clone() for k, v in params.items()}, val_loss, 0
        else:
            stale += 1
            if stale >= s["patience"]:
                break
    buffers = population_stats(best, ctx.buffers, data, ctx.tasks, s["bn_stat_windows"], rng)
    return Pretrained(best, buffers, {"epochs": len(history), "validation_loss": history,
                                      "best_validation_loss": best_loss})


def inner_rule(s: dict) -> str:
    """The inner step rule of a MAML-style settings block: "mean", "sum" or "minibatch" ("finetune",
    which the harness resolves to [finetune] step, reads as the default "mean" when called without it)."""
    rule = s.get("inner_step", "mean")
    return "mean" if rule == "finetune" else rule


def meta_config(s: dict, first_order: bool = False) -> engine.MetaConfig:
    """The engine's MetaConfig of a MAML-style settings block: alpha in the rule's units (times
    n_support under "sum"), and a mini-batch inner step only where its batches are smaller than the
    support set (else it is the mean rule)."""
    rule = inner_rule(s)
    inner_batch = s.get("inner_batch_size") if rule == "minibatch" else None
    return engine.MetaConfig(inner_lr=s["inner_lr"] * (s["n_support"] if rule == "sum" else 1),
                             inner_steps=s["inner_steps"], first_order=first_order, batched=s.get("batched", False),
                             fused=s.get("fused", False) and not s.get("batched", False),
                             query_bn=s.get("query_bn", "own"),
                             inner_batch=inner_batch if inner_batch and inner_batch < s["n_support"] else None)


def meta_pretrain(ctx: PretrainContext, first_order: bool, weights: LossWeights | None = None) -> Pretrained:
    """MAML (or first-order MAML) meta-training: every meta-epoch visits every training task once.

    settings (MAML_DEFAULTS): outer "algorithm1" takes one plain gradient step per epoch at beta on the
    query losses summed over all tasks (computed meta_batch tasks at a time); "adam" one Adam step per
    meta-batch. The inner step is alpha times the gradient of the mean support loss, of the summed loss
    (inner_step = "sum": alpha * n_support on the mean), or an epoch of mini-batches of
    `inner_batch_size` windows ("minibatch"; the harness resolves "finetune" to the rule it follows,
    fewshotgait.harness.config.pretraining_settings)."""
    weights = ctx.weights if weights is None else weights
    s, data, rng = ctx.settings, ctx.data, ctx.rng()
    cfg = meta_config(s, first_order)
    outer = s.get("outer", "adam")
    learner = engine.MetaLearner(model.init_params(ctx.model, ctx.generator(), device=ctx.device), ctx.buffers, cfg,
                                 meta_lr=s["meta_lr"], weights=weights, outer=outer)
    history = []
    chunks = -(-len(ctx.tasks) // s["meta_batch"])
    for epoch in range(s["meta_epochs"]):
        order = np.arange(len(ctx.tasks)) if outer == "algorithm1" else rng.permutation(len(ctx.tasks))
        batches = (task_batch(data, [ctx.tasks[i] for i in order[b * s["meta_batch"]:(b + 1) * s["meta_batch"]]],
                              s["n_support"], s["n_query"], rng, s.get("support", "random"), cfg.inner_batch)
                   for b in range(chunks))

        def tick(b, epoch=epoch):  # counted in meta-batches (chunks) so the bar moves
            ctx.progress(f"meta-batch (epoch {epoch + 1}/{s['meta_epochs']})", epoch * chunks + b + 1,
                         s["meta_epochs"] * chunks)

        if outer == "algorithm1":
            history.append(learner.step_sum(batches, tick) / len(ctx.tasks))
        else:
            losses = []
            for b, batch in enumerate(batches):
                losses.append(learner.step(batch) / batch.x_support.shape[0])
                tick(b)
            history.append(float(np.mean(losses)))
    params = learner.state()
    buffers = population_stats(params, ctx.buffers, data, ctx.tasks, s["bn_stat_windows"], rng)
    return Pretrained(params, buffers, {"meta_epochs": s["meta_epochs"], "query_loss": history})


def task_batch(data: WindowedData, tasks: list[Task], n_support: int, n_query: int,
               rng: np.random.Generator, support: str = "random", inner_batch: int | None = None) -> engine.TaskBatch:
    """Support and query sets of `tasks` (sample_support_query, or contiguous_support_query for support =
    "contiguous"). With inner_batch (a mini-batch inner step, whose batches are consecutive slices of
    the support as stored) each task's support windows are stored in a random order."""
    draw = contiguous_support_query if support == "contiguous" else sample_support_query
    support_ends, query_ends = zip(*(draw(t, data.window, n_support, n_query, rng) for t in tasks))
    support_ends, query_ends = np.stack(support_ends), np.stack(query_ends)
    if inner_batch and inner_batch < n_support:
        support_ends = np.stack([rng.permutation(ends) for ends in support_ends])
    xs, ys = windows_and_labels(data, support_ends.reshape(-1))
    xq, yq = windows_and_labels(data, query_ends.reshape(-1))
    b = len(tasks)
    return engine.TaskBatch(xs.reshape(b, n_support, *xs.shape[1:]), Labels(*(t.reshape(b, n_support) for t in ys)),
                            xq.reshape(b, n_query, *xq.shape[1:]), Labels(*(t.reshape(b, n_query) for t in yq)))


def random_init(ctx: PretrainContext) -> Pretrained:
    """No pre-training: a seeded random initialisation (input scaling still from training data)."""
    return Pretrained(model.init_params(ctx.model, ctx.generator(), device=ctx.device), dict(ctx.buffers), {})


def _protocol(finetuning: FineTuning | None, bn: str | None, weights: LossWeights | None) -> FineTuning:
    """The FineTuning to use; `bn=` and `weights=`, a shorthand for a one-off call (the benchmarks, the
    tests), override its fields."""
    finetuning = FineTuning() if finetuning is None else finetuning
    changes = {}
    if bn is not None:
        changes["bn_stats"] = bn
    if weights is not None:
        changes["weights"] = weights
    return dataclasses.replace(finetuning, **changes) if changes else finetuning


def finetune(pretrained: Pretrained, calibration: Calibration, steps: int, lr: float,
             finetuning: FineTuning | None = None, *, bn: str | None = None,
             trainable: Collection[str] | None = None, weights: LossWeights | None = None) -> list[Predictor]:
    """SGD on the calibration set as `finetuning` says (method.FineTuning: the step definition, the
    BatchNorm statistics, the loss weights); a Predictor after each of 0..steps steps.

    BatchNorm "running": the pre-training statistics throughout (fine-tuning and deployment).
    "calibration": the calibration set's statistics, recomputed for the parameters of each update
    (and differentiated through, as a full-batch train-mode BatchNorm is); the predictor keeps the
    final ones fixed: what a MAML inner step and a from-scratch model see. Never the evaluation
    windows' own statistics.
    """
    return finetune_many(pretrained, [calibration], steps, lr, finetuning, bn=bn, trainable=trainable,
                         weights=weights)[0]


def finetune_many(pretrained: Pretrained, calibrations: list[Calibration], steps: int, lr: float,
                  finetuning: FineTuning | None = None, *, bn: str | None = None,
                  trainable: Collection[str] | None = None,
                  weights: LossWeights | None = None, step_sizes=None) -> list[list[Predictor]]:
    """`finetune` of every calibration set, all sets at once (fewshotgait.engine.fused, sets of different
    sizes padded and weighted); the same Predictors as one `finetune_reference` each, to float precision.

    step_sizes (learned per-parameter step sizes, e.g. Meta-SGD's or LSLR's): a dict name -> tensor
    broadcastable to the parameter, used at every step, or a list of such dicts indexed by step (the
    last one repeating past its end). Name k then moves by lr * step_sizes_j[k] times its gradient at
    step j, with the step rule's scale as for lr (n_b under "sum"; each mini-batch under "minibatch"),
    and only the names of step j's dict move (pass lr = 1 to use the step sizes as they are). Names
    outside every dict stay the input tensors; `trainable`, if given, must contain them all."""
    ft = _protocol(finetuning, bn, weights)
    if not calibrations:
        return []
    if step_sizes is not None:
        engine.check_step_sizes(pretrained.params, fused.step_size_list(step_sizes), trainable)
    if fused.supports(pretrained.params):
        FINETUNE_PATHS["fused"] += 1
        runs = fused.fused_finetune_many(pretrained.params, pretrained.buffers, [c.x for c in calibrations],
                                         [c.y for c in calibrations], lr, steps, bn_stats=ft.bn_stats,
                                         trainable=trainable, weights=ft.weights, step=ft.step,
                                         batches=minibatch_plan(calibrations, steps, ft) if ft.step == "minibatch" else None,
                                         step_sizes=step_sizes)
        return [[Predictor(p, pretrained.buffers, stats) for p, stats in run] for run in runs]
    FINETUNE_PATHS["reference"] += 1
    return [finetune_reference(pretrained, c, steps, lr, ft, trainable=trainable, batches=batches, step_sizes=step_sizes)
            for c, batches in zip(calibrations, minibatch_plan(calibrations, steps, ft) if ft.step == "minibatch"
                                  else [None] * len(calibrations))]


def minibatch_plan(calibrations: list[Calibration], steps: int, ft: FineTuning) -> list[list[list[np.ndarray]]]:
    """For each set, for each of `steps` epochs, the index arrays of its mini-batches (seeded by ft.seed
    and the set's position, so a set's batches do not depend on the other sets)."""
    plans = []
    for index, c in enumerate(calibrations):
        rng = np.random.default_rng([ft.seed, index])
        n = len(c.x)
        epochs = []
        for _ in range(steps):
            order = rng.permutation(n)
            epochs.append([order[i:i + ft.batch_size] for i in range(0, n, ft.batch_size)])
        plans.append(epochs)
    return plans


def finetune_reference(pretrained: Pretrained, calibration: Calibration, steps: int, lr: float,
                       finetuning: FineTuning | None = None, *, bn: str | None = None,
                       trainable: Collection[str] | None = None, weights: LossWeights | None = None,
                       batches: list[list[np.ndarray]] | None = None, step_sizes=None) -> list[Predictor]:
    """`finetune` through plain autograd on model.loss, one calibration set (the reference);
    step_sizes as finetune_many."""
    ft = _protocol(finetuning, bn, weights)
    if ft.step == "minibatch" and batches is None:
        batches = minibatch_plan([calibration], steps, ft)[0]
    trajectory = engine.finetune_trajectory(
        pretrained.params, pretrained.buffers, calibration.x, calibration.y, lr, steps, weights=ft.weights,
        bn_stats="running" if ft.bn_stats == "running" else "batch", trainable=trainable, step=ft.step,
        batches=batches, step_sizes=step_sizes)
    if ft.bn_stats == "running":
        return [Predictor(p, pretrained.buffers, "running") for p in trajectory]
    return [Predictor(p, pretrained.buffers, model.bn_batch_stats(p, pretrained.buffers, calibration.x))
            for p in trajectory]
