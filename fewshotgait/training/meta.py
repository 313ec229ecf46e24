"""The training procedures of the meta-learners that came after MAML: ANIL, Meta-SGD, MAML with
learned per-step, per-layer step sizes (LSLR) and Reptile. docs/METHODS.md states each rule, its
source and every default; the method files in methods/ only compose these.

- ANIL, Meta-SGD and LSLR share MAML's meta-training loop (`meta_train`): the same task batches
  (training.task_batch), the same outer rules ("algorithm1": one plain gradient step per meta-epoch
  at beta on the query losses summed over every task; "adam": Adam at beta per meta-batch), with
  the meta-gradient from fewshotgait.engine.metagrad.meta_loss_and_grad. ANIL restricts the inner
  step to the heads (`trainable=`); Meta-SGD and LSLR hand it learned step sizes (`step_sizes=`)
  and update them with theta.
- Reptile (`reptile_pretrain`) needs no meta-gradient: k SGD steps on each task's support set
  (training.finetune_many), then theta <- theta + epsilon * mean_i(theta'_i - theta).

Learned step sizes live in the artifact's buffers as "step_size/<j>/<parameter name>" (per-rule
units: what multiplies the gradient of the loss the inner step rule defines, as maml.inner_lr);
`step_sizes_of` reads them back and `without_step_sizes` strips them for prediction.
"""
from __future__ import annotations

import numpy as np
import torch

from fewshotgait import model
from fewshotgait.data.windows import Task
from fewshotgait.engine import metagrad as engine
from fewshotgait.training.interface import Calibration, FineTuning, PretrainContext, Pretrained
from fewshotgait.model import FEATURE_EXTRACTOR_FROZEN, HEADS, LossWeights, Params
from fewshotgait.training.finetune import (MAML_DEFAULTS, finetune_many, inner_rule, meta_config, population_stats,
                                  task_batch, windows_and_labels)

StepSizes = list[dict[str, torch.Tensor]]

# ANIL (Raghu et al., ICLR 2020): MAML's hyperparameters (the paper trains ANIL with MAML's settings),
# so this package's MAML defaults, inner-fold alpha and beta included (training.MAML_DEFAULTS).
ANIL_DEFAULTS = {
    **MAML_DEFAULTS,
    # Which parameters the inner loop (and fine-tuning) adapts. "heads": the three output heads
    # (model.HEADS: mode.*, phase.*, incline.*), ANIL's "head" as the task-specific layers after the
    # shared representation h (the ReLU Linear "features" feeds all three heads, so it is body).
    # "after_feature_extractor": everything outside model.FEATURE_EXTRACTOR_FROZEN (conv and its
    # BatchNorm), the reproduced paper's feature extractor and TL's trainable set.
    "inner_params": "heads",
}
INNER_PARAMS = ("heads", "after_feature_extractor")

# Meta-SGD (Li et al., 2017, arXiv:1707.09835): one inner step theta' = theta - alpha o grad, alpha
# parameter-shaped and meta-learned with theta; the rest is this package's MAML setting.
METASGD_DEFAULTS = {
    **MAML_DEFAULTS,
    # alpha starts at this package's inner-fold MAML alpha (MAML_DEFAULTS["inner_lr"], per summed-loss
    # step under the `sum` rule): the paper draws alpha at random from a range chosen for its own
    # data, which does not transfer. `tune.parameter = inner_lr` tunes this initial value.
    "inner_lr": MAML_DEFAULTS["inner_lr"],
    "inner_steps": 1,  # the paper's: Meta-SGD learns in one step
    # "multiples": the outer rule updates alpha / alpha_0 (starting at 1) at beta, so beta moves the
    # step sizes at the relative rate it moves theta; "values": alpha itself at beta, the paper's
    # literal rule, where (at alpha_0 = 2.8e-6 and beta = 7.9e-4) a single update may move alpha by
    # many times alpha_0. This package's choice: the paper's alpha (~0.005-0.1) and beta (0.001) are
    # commensurate, these are not.
    "step_sizes_as": "multiples",
}
STEP_SIZES_AS = ("multiples", "values")

# MAML with learned per-step, per-layer step sizes ("LSLR", Antoniou, Edwards, Storkey, ICLR 2019).
LSLR_DEFAULTS = {
    **METASGD_DEFAULTS,
    # N inner steps, one learned step size per parameter tensor per step, each starting at alpha
    # (this package's inner-fold MAML alpha). 5: the paper's experiments (the authors' MAML++
    # configurations train and evaluate with 5 inner steps); beyond N fine-tuning steps the last
    # step's sizes repeat.
    "inner_steps": 5,
}

# Reptile (Nichol, Achiam, Schulman, 2018, arXiv:1803.02999): k SGD steps on one task's data, no query
# split, theta <- theta + epsilon * mean_i(theta'_i - theta) over a meta-batch.
REPTILE_DEFAULTS = {
    "meta_epochs": MAML_DEFAULTS["meta_epochs"],  # this package's MAML budget (each visits every task)
    "meta_batch": 5,  # tasks per outer update: the paper's (Omniglot and Mini-ImageNet, Table 3 / App. A)
    "inner_steps": 5,  # k: the paper's Omniglot setting (5; Mini-ImageNet 8)
    # The inner SGD step size: this package's inner-fold MAML alpha (per summed-loss step under `sum`).
    # The paper's inner optimiser is Adam at 1e-3 on mini-batches of 10 images: different in kind.
    "inner_lr": MAML_DEFAULTS["inner_lr"],
    # epsilon, the outer step: the paper's 1, annealed linearly to `meta_lr_final` (the paper's 0) over
    # all outer updates. `tune.parameter = meta_lr` tunes its initial value.
    "meta_lr": 1.0,
    "meta_lr_final": 0.0,
    # Each task's support set: n_support windows drawn as maml.support ("contiguous": one segment of
    # consecutive windows, what a deployed model is fine-tuned on; "random"). No query set (Reptile has
    # none). 80: this package's MAML n (the paper's n).
    "n_support": MAML_DEFAULTS["n_support"],
    "support": "contiguous",
    # The inner step: "finetune" follows [finetune] step (mean, sum or minibatch), as MAML's does.
    "inner_step": "finetune",
    "bn_stat_windows": MAML_DEFAULTS["bn_stat_windows"],
}


def head_names(params: Params, which: str) -> list[str]:
    """The parameters ANIL adapts (ANIL_DEFAULTS["inner_params"])."""
    if which not in INNER_PARAMS:
        raise ValueError(f"inner_params must be one of {INNER_PARAMS}, got {which!r}")
    if which == "heads":
        return [k for k in params if k.split(".")[0] in HEADS]
    return [k for k in params if k not in FEATURE_EXTRACTOR_FROZEN]


# ------------------------------------------------------------------------------ the MAML loop
def initial_factors(params: Params, s: dict, per_layer: bool) -> tuple[StepSizes, float, float]:
    """The learned step sizes' leaves, one dict per inner step, and (base, unit): what is handed to the
    engine is base * factor (base carries the rule's scale: n_support under `sum`), what is stored is
    unit * factor (per-rule units). Meta-SGD: parameter-shaped; LSLR: one 0-d tensor per tensor."""
    if s.get("step_sizes_as", "multiples") not in STEP_SIZES_AS:
        raise ValueError(f"step_sizes_as must be one of {STEP_SIZES_AS}, got {s['step_sizes_as']!r}")
    rule = inner_rule(s)
    if rule == "minibatch":
        raise ValueError("learned step sizes need a full-batch inner step: set inner_step to 'mean' or 'sum'"
                         " (finetune.step = 'minibatch' has no per-step step size to learn)")
    alpha = float(s["inner_lr"])
    multiples = s.get("step_sizes_as", "multiples") == "multiples"
    unit = alpha if multiples else 1.0
    start = 1.0 if multiples else alpha
    factors = [{k: (torch.full((), start, dtype=v.dtype, device=v.device) if per_layer
                    else torch.full_like(v, start)).requires_grad_(True) for k, v in params.items()}
               for _ in range(s["inner_steps"])]
    return factors, unit * (s["n_support"] if rule == "sum" else 1), unit


def meta_train(ctx: PretrainContext, *, inner_params: str | None = None,
               step_sizes: str | None = None, weights: LossWeights | None = None) -> Pretrained:
    """MAML's meta-training loop (training.meta_pretrain's batching and outer rules) for ANIL
    (`inner_params`: the inner loop adapts head_names(params, inner_params) only) and for learned step
    sizes (`step_sizes`: "parameter" for Meta-SGD, "layer" for LSLR), second order."""
    weights = ctx.weights if weights is None else weights
    s, data, rng = ctx.settings, ctx.data, ctx.rng()
    cfg = meta_config(s)
    params = {k: v.detach().clone().requires_grad_(True)
              for k, v in model.init_params(ctx.model, ctx.generator(), device=ctx.device).items()}
    factors, base, unit = initial_factors(params, s, step_sizes == "layer") if step_sizes else ([], 1.0, 1.0)
    outer = s.get("outer", "adam")
    leaves = list(params.values()) + [f for step in factors for f in step.values()]
    optimizer = (torch.optim.Adam if outer == "adam" else torch.optim.SGD)(leaves, lr=s["meta_lr"])
    names = head_names(params, inner_params) if inner_params else None
    fixed = None
    if names is not None and cfg.inner_batch is None:
        # ANIL's inner loop as constant step sizes on the heads' names only (the engine's step_sizes
        # path; fused, it computes the trunk's features once per task); a mini-batch inner step goes
        # through `trainable` (the per-task loop).
        like = params[names[0]]  # the parameters' dtype: a float32 alpha would round a float64 run's
        fixed = [dict.fromkeys(names, torch.tensor(cfg.inner_lr, dtype=like.dtype, device=like.device))] * s["inner_steps"]
    history, chunks = [], -(-len(ctx.tasks) // s["meta_batch"])

    def update(grads: list[torch.Tensor]) -> None:
        for leaf, g in zip(leaves, grads):
            leaf.grad = g.to(leaf.dtype)
        optimizer.step()

    for epoch in range(s["meta_epochs"]):
        order = np.arange(len(ctx.tasks)) if outer == "algorithm1" else rng.permutation(len(ctx.tasks))
        summed, losses = None, []
        for b in range(chunks):
            batch = task_batch(data, [ctx.tasks[i] for i in order[b * s["meta_batch"]:(b + 1) * s["meta_batch"]]],
                               s["n_support"], s["n_query"], rng, s.get("support", "random"), cfg.inner_batch)
            loss, grads = _meta_gradient(params, ctx.buffers, batch, cfg, weights, names, factors, base, fixed)
            if outer == "adam":
                update(grads)
                losses.append(loss / batch.x_support.shape[0])
            else:
                summed = grads if summed is None else [a + g for a, g in zip(summed, grads)]
                losses.append(loss)
            ctx.progress(f"meta-batch (epoch {epoch + 1}/{s['meta_epochs']})", epoch * chunks + b + 1,
                         s["meta_epochs"] * chunks)
        if outer == "algorithm1":
            update(summed)
            history.append(sum(losses) / len(ctx.tasks))
        else:
            history.append(float(np.mean(losses)))
    final = {k: v.detach().clone() for k, v in params.items()}
    buffers = population_stats(final, ctx.buffers, data, ctx.tasks, s["bn_stat_windows"], rng)
    info = {"meta_epochs": s["meta_epochs"], "query_loss": history,
            **({"inner_params": inner_params} if inner_params else {})}
    for j, step in enumerate(factors):
        for k, f in step.items():
            buffers[f"step_size/{j}/{k}"] = (unit * f).detach().clone()
    if factors:  # how far the step sizes moved from alpha_0, per inner step: mean and range of alpha / alpha_0
        ratios = [torch.cat([(unit * f).detach().reshape(-1) for f in step.values()]) / float(s["inner_lr"])
                  for step in factors]
        info["step_size_ratio"] = [{"mean": float(r.mean()), "min": float(r.min()), "max": float(r.max())}
                                   for r in ratios]
    return Pretrained(final, buffers, info)


def _meta_gradient(params, buffers, batch, cfg, weights, trainable, factors: StepSizes, base: float,
                   fixed: StepSizes | None = None):
    """(summed query loss, gradients of params then of every factor, in `leaves` order). `fixed`:
    constant step sizes (ANIL), whose gradients are not needed."""
    if fixed is not None:
        loss, grads, _ = engine.meta_loss_and_grad(params, buffers, batch, cfg, weights, step_sizes=fixed)
        return float(loss), [grads[k] for k in params]
    if not factors:
        loss, grads = engine.meta_loss_and_grad(params, buffers, batch, cfg, weights, trainable=trainable)
        return float(loss), [grads[k] for k in params]
    sizes = [{k: base * f.detach() for k, f in step.items()} for step in factors]
    loss, grads, size_grads = engine.meta_loss_and_grad(params, buffers, batch, cfg, weights, trainable=trainable,
                                                        step_sizes=sizes)
    # d/d factor = base * d/d (base * factor): the chain rule through the scale the engine never sees.
    return float(loss), [grads[k] for k in params] + [base * g[k] for g, step in zip(size_grads, factors)
                                                      for k in step]


# ------------------------------------------------------------------------------ learned step sizes
def step_sizes_of(pretrained: Pretrained) -> StepSizes:
    """The learned step sizes stored in an artifact's buffers, one dict per inner step (per-rule units)."""
    steps: dict[int, dict[str, torch.Tensor]] = {}
    for key, value in pretrained.buffers.items():
        if key.startswith("step_size/"):
            _, j, name = key.split("/", 2)
            steps.setdefault(int(j), {})[name] = value
    return [steps[j] for j in sorted(steps)]


def without_step_sizes(pretrained: Pretrained) -> Pretrained:
    """The artifact as a predictor sees it: the model's buffers only."""
    return Pretrained(pretrained.params, {k: v for k, v in pretrained.buffers.items() if not k.startswith("step_size/")},
                      pretrained.info)


def finetune_learned(pretrained: Pretrained, calibrations: list[Calibration], steps: int, scale: float,
                     finetuning: FineTuning):
    """SGD on each calibration set at the learned step sizes times `scale` (the method's lr), fine-tuning
    step k at inner step k's sizes, the last repeating beyond N (as finetuning says: step rule, BatchNorm
    statistics, loss weights)."""
    learned = step_sizes_of(pretrained)
    if not learned:
        raise ValueError("this pre-trained model has no learned step sizes (buffers step_size/<j>/<name>)")
    # finetune_many applies the step rule's scale (n under "sum") and repeats the last step's sizes.
    return finetune_many(without_step_sizes(pretrained), calibrations, steps, scale, finetuning, step_sizes=learned)


# ------------------------------------------------------------------------------ Reptile
def support_ends(task: Task, window: int, n: int, how: str, rng: np.random.Generator) -> np.ndarray:
    """One task's support windows (no query): `n` consecutive windows at a random place ("contiguous"),
    or n drawn at random from the trial ("random", with replacement only if too few)."""
    ends = task.window_ends(window)
    if how == "contiguous":
        if len(ends) < n:
            raise ValueError(f"trial {task.subject}/{task.trial}: {len(ends)} windows, too few for a support of {n}")
        start = int(rng.integers(0, len(ends) - n + 1))
        return ends[start:start + n]
    return rng.choice(ends, size=n, replace=len(ends) < n)


def reptile_epsilon(s: dict, update: int, total: int) -> float:
    """The outer step at update `update` of `total`: linear from meta_lr to meta_lr_final (the paper's
    frac_done schedule)."""
    done = update / total
    return (1 - done) * s["meta_lr"] + done * s["meta_lr_final"]


def reptile_update(theta: Params, adapted: list[Params], epsilon: float) -> Params:
    """theta + epsilon * mean_i(theta'_i - theta) (the paper's Algorithm 2, batched)."""
    return {k: theta[k] + epsilon * torch.stack([a[k] - theta[k] for a in adapted]).mean(0) for k in theta}


def reptile_pretrain(ctx: PretrainContext, weights: LossWeights | None = None) -> Pretrained:
    """Reptile: every meta-epoch visits every training task once, in meta-batches of `meta_batch`; each
    task's support set gets k = inner_steps SGD steps at inner_lr by the inner step rule (BatchNorm with
    the support set's statistics, as MAML's inner step), then one interpolation step of the schedule."""
    weights = ctx.weights if weights is None else weights
    s, data, rng = ctx.settings, ctx.data, ctx.rng()
    theta = model.init_params(ctx.model, ctx.generator(), device=ctx.device)
    chunks = -(-len(ctx.tasks) // s["meta_batch"])
    total, history = s["meta_epochs"] * chunks, []
    for epoch in range(s["meta_epochs"]):
        order = rng.permutation(len(ctx.tasks))
        moved = []
        for b in range(chunks):
            tasks = [ctx.tasks[i] for i in order[b * s["meta_batch"]:(b + 1) * s["meta_batch"]]]
            calibrations = [Calibration(*windows_and_labels(data, support_ends(t, data.window, s["n_support"], s["support"], rng)))
                            for t in tasks]
            ft = FineTuning(step=inner_rule(s), batch_size=s.get("inner_batch_size") or s["n_support"],
                            bn_stats="calibration", weights=weights, seed=int(rng.integers(2**31)))
            runs = finetune_many(Pretrained(theta, ctx.buffers), calibrations, s["inner_steps"], s["inner_lr"], ft)
            adapted = [run[-1].params for run in runs]
            epsilon = reptile_epsilon(s, epoch * chunks + b, total)
            moved.append(float(torch.stack([_norm(a, theta) for a in adapted]).mean()))
            theta = reptile_update(theta, adapted, epsilon)
            ctx.progress(f"meta-batch (epoch {epoch + 1}/{s['meta_epochs']})", epoch * chunks + b + 1, total)
        history.append(float(np.mean(moved)))
    buffers = population_stats(theta, ctx.buffers, data, ctx.tasks, s["bn_stat_windows"], rng)
    # inner_distance: mean |theta'_i - theta| (all parameters, L2) per epoch, how far the inner loop moves.
    return Pretrained({k: v.detach().clone() for k, v in theta.items()}, buffers,
                      {"meta_epochs": s["meta_epochs"], "inner_distance": history})


def _norm(a: Params, b: Params) -> torch.Tensor:
    return torch.sqrt(sum(((a[k] - b[k]) ** 2).sum() for k in a))

