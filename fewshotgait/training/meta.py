"""Meta-training: MAML and first-order MAML, and the meta-learners that came after them that share
their loop (ANIL, Meta-SGD, MAML with learned per-step, per-layer step sizes). docs/METHODS.md states
each rule, its source and every default; the method files in methods/ only compose these.

- MAML and FOMAML (`meta_pretrain`) run engine.MetaLearner: every meta-epoch visits every training task
  once; outer "algorithm1" is one plain gradient step per meta-epoch at beta on the query losses summed
  over every task, "adam" Adam at beta per meta-batch.
- ANIL, Meta-SGD and LSLR (`meta_train`) use the same task batches and outer rules, with the
  meta-gradient from fewshotgait.engine.metagrad.meta_loss_and_grad. ANIL restricts the inner step to
  the heads; Meta-SGD and LSLR hand it learned step sizes and update them with theta.

Learned step sizes live in the artifact's buffers as "step_size/<j>/<parameter name>" (per-rule
units: what multiplies the gradient of the loss the inner step rule defines, as maml.inner_lr);
fewshotgait.training.finetune.step_sizes_of reads them back.
"""
from __future__ import annotations

import numpy as np
import torch

from fewshotgait import model
from fewshotgait.engine import metagrad as engine
from fewshotgait.model import FEATURE_EXTRACTOR_FROZEN, HEADS, LossWeights, Params
from fewshotgait.training.batches import population_stats, task_batch
from fewshotgait.training.interface import PretrainContext, Pretrained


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
