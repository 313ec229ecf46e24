"""Meta-training: one loop (`meta_train`) for MAML, first-order MAML and the meta-learners that came
after them and share it: ANIL (the inner step on the heads only), Meta-SGD and MAML with learned
per-step, per-layer step sizes (LSLR). docs/METHODS.md states each rule, its source and every
default; the method files in methods/ only compose these.

Every meta-epoch visits every training task once, in meta-batches of `meta_batch` task batches
(training.batches.task_batch). The outer rule is "algorithm1" (the paper's Algorithm 1: one plain
gradient step per meta-epoch at beta on the query losses summed over every task, meta_batch only
how many are computed at once) or "adam" (Adam at beta per meta-batch). engine.MetaLearner holds theta
and the optimiser; the methods differ only in what they hand it: which names the inner step adapts
(ANIL's heads, as constant step sizes on those names) and learned step sizes (Meta-SGD: one per
parameter element; LSLR: one per tensor and inner step), meta-learned with theta.

Learned step sizes live in the artifact's buffers as "step_size/<j>/<parameter name>" (per-rule
units: what multiplies the gradient of the loss the inner step rule defines, as maml.inner_lr);
fewshotgait.training.finetune.step_sizes_of reads them back.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import torch

from fewshotgait import model
from fewshotgait.engine import metagrad as engine
from fewshotgait.errors import ConfigError
from fewshotgait.model import FEATURE_EXTRACTOR_FROZEN, HEADS, LossWeights, Params
from fewshotgait.settings import DictSettings, Settings, setting
from fewshotgait.training.batches import meta_training_tasks, population_stats, task_batch
from fewshotgait.training.interface import PretrainContext, Pretrained

OUTERS = ("algorithm1", "adam")
SUPPORTS = ("contiguous", "random")
QUERY_BNS = ("support", "own")
INNER_STEPS = ("finetune", "mean", "sum", "minibatch")
INNER_PARAMS = ("heads", "after_feature_extractor")  # what ANIL's inner loop adapts
STEP_SIZES_AS = ("multiples", "values")  # how Meta-SGD and LSLR learn their step sizes

StepSizes = list[dict[str, torch.Tensor]]

# The alpha and beta below: the paper tunes both and reports neither.
INNER_FOLD_TUNED = ("MAML's, from the step-rule study's tuning under the `sum` rule on one inner fold (outer fold"
                    " S01, validation subject S05, 4 probes of 8 meta-epochs), used for every outer fold, S05's"
                    " included (a placeholder: reproduce selects it per fold, nested);"
                    " docs/results/2026-12-18-step-rule-study.md")


@dataclass(frozen=True)
class MetaSettings(Settings):
    """A MAML-style meta-learner's settings, at MAML's defaults (methods/maml.py reads them as they are;
    FOMAML, ANIL, Meta-SGD and LSLR subclass them)."""

    meta_epochs: int = setting(200, affects="pretraining", at_least=0, inherit="meta_epochs",
                               source="the paper's 200 meta-epochs (Sec. IV-C); each visits every training task")
    # "algorithm1": the paper's Algorithm 1 (line 9) and outer-loop equation, one plain gradient step per
    # meta-epoch at beta on the query losses summed over every training task. "adam": Adam at beta on each
    # meta-batch (several updates per epoch), this package's earlier default.
    outer: str = setting("algorithm1", affects="pretraining", choices=OUTERS,
                         source="the paper's Algorithm 1, line 9")
    meta_batch: int = setting(32, source='argument (docs/PROTOCOL.md "MAML\'s meta-training"): under outer = algorithm1 only how many tasks are computed at once, a memory knob', affects="pretraining", at_least=1, inherit="meta_batch",
                              doc='tasks per meta-update ("adam"), per gradient chunk ("algorithm1")')
    n_support: int = setting(80, affects="pretraining", at_least=1, source="the paper's n (Sec. IV-C)")
    n_query: int = setting(120, affects="pretraining", at_least=1, source="the paper's m (Sec. IV-C)")
    # "contiguous": one segment of n_support consecutive windows at a seeded random place in the trial, the
    # query from the windows that share no frame with it: what a deployed model is fine-tuned on.
    # "random": n_support + n_query windows drawn at random from the whole trial.
    support: str = setting("contiguous", source='this package\'s reading (docs/PROTOCOL.md "MAML\'s meta-training"): task adaptation simulates deployment fine-tuning (Sec. III-B), on one contiguous segment', affects="pretraining", choices=SUPPORTS)
    # "support": the query normalised with the support set's BatchNorm statistics at the adapted
    # parameters, as a deployed model normalises with its calibration set's. "own": its own statistics.
    query_bn: str = setting("support", source='argument (docs/PROTOCOL.md "MAML\'s meta-training"): the query loss scores what deployment runs', affects="pretraining", choices=QUERY_BNS)
    inner_steps: int = setting(1, affects="pretraining", inherit="inner_steps",
                               source="the paper's Algorithm 1, line 6: one gradient step (Sec. III-B)")
    # "finetune" follows [finetune] step (the paper uses the same losses in meta-training and
    # fine-tuning), or "mean", "sum", "minibatch" as FineTuning.step ("minibatch": an epoch of
    # mini-batches of finetune.batch_size support windows; with batch_size >= n_support, the mean rule).
    inner_step: str = setting("finetune", source='this package\'s reading (docs/PROTOCOL.md "MAML\'s meta-training"): the same loss functions in meta-training and fine-tuning (Sec. III-B, Loss function design)', affects="pretraining", choices=INNER_STEPS)
    inner_lr: float = setting(2.8e-6, affects="pretraining", source=INNER_FOLD_TUNED,
                              doc="alpha, per summed-loss step under `sum` (2.8e-6 x 80 = 2.2e-4 on the mean loss)")
    meta_lr: float = setting(7.9e-4, affects="pretraining", source=INNER_FOLD_TUNED, doc="beta")
    batched: bool = setting(False, source='argument (docs/ENGINE_NOTES.md "Throughput of the plain options"): vmap is no faster on the CPU', affects="pretraining",
                            doc="vmap over the meta-batch; no faster on CPU (docs/ENGINE_NOTES.md)")
    # The folded first-layer engine (fewshotgait.engine.fused): the same meta-gradient, several times
    # faster; false runs the per-task autograd loop (or vmap with batched = true).
    fused: bool = setting(True, source='argument (docs/PROTOCOL.md "Defaults without a source of their own"): the same meta-gradient as autograd, several times faster', affects="pretraining")
    bn_stat_windows: int = setting(20_000, source='assumption (docs/PROTOCOL.md "Defaults without a source of their own"): enough training windows for stable BatchNorm statistics', affects="pretraining", at_least=1, inherit="bn_stat_windows",
                                   doc="training windows for the deployment BatchNorm statistics")
    # Derived, never set: finetune.batch_size where the inner step resolves to "minibatch".
    inner_batch_size: int | None = setting(None, affects="pretraining", settable=False)

    def for_pretraining(self, finetune) -> MetaSettings:
        rule, batch = resolved_inner_step(self.inner_step, self.n_support, finetune)
        return dataclasses.replace(self, inner_step=rule, inner_batch_size=batch)


def resolved_inner_step(inner_step: str, n_support: int, finetune) -> tuple[str, int | None]:
    """(rule, mini-batch size or None) of an inner step: "finetune" follows [finetune] step, and
    "minibatch" takes finetune.batch_size, or becomes the mean rule it equals where one batch holds
    the whole support set."""
    rule = finetune.step if inner_step == "finetune" else inner_step
    if rule != "minibatch":
        return rule, None
    if finetune.batch_size >= n_support:
        return "mean", None
    return "minibatch", finetune.batch_size


def settings_for_pretraining(settings: Settings, finetune) -> Settings:
    """What pre-training reads of a settings section (its `for_pretraining`); a dict-declared section
    (a plugin's older settings_defaults) with an inner_step resolves it as MetaSettings does."""
    if isinstance(settings, DictSettings) and "inner_step" in settings:
        rule, batch = resolved_inner_step(settings.inner_step, getattr(settings, "n_support", 0), finetune)
        values = {**dict(settings.values), "inner_step": rule, **({"inner_batch_size": batch} if batch else {})}
        return DictSettings(tuple(values.items()), settings.defaults)
    return settings.for_pretraining(finetune)


def _get(s, key: str, default):
    """A setting that a dict-declared section may lack (typed sections hold every key)."""
    return getattr(s, key, default)


def inner_rule(s) -> str:
    """The inner step rule of MAML-style settings: "mean", "sum" or "minibatch" ("finetune", which the
    harness resolves to [finetune] step, reads as the default "mean" when called without it)."""
    rule = _get(s, "inner_step", "mean")
    return "mean" if rule == "finetune" else rule


def meta_config(s, first_order: bool = False) -> engine.MetaConfig:
    """The engine's MetaConfig of MAML-style settings: alpha in the rule's units (times n_support under
    "sum"), and a mini-batch inner step only where its batches are smaller than the support set."""
    rule = inner_rule(s)
    inner_batch = _get(s, "inner_batch_size", None) if rule == "minibatch" else None
    return engine.MetaConfig(inner_lr=s.inner_lr * (s.n_support if rule == "sum" else 1),
                             inner_steps=s.inner_steps, first_order=first_order, batched=_get(s, "batched", False),
                             fused=_get(s, "fused", False) and not _get(s, "batched", False),
                             query_bn=_get(s, "query_bn", "own"),
                             inner_batch=inner_batch if inner_batch and inner_batch < s.n_support else None)


def head_names(params: Params, which: str) -> list[str]:
    """The parameters ANIL adapts (its settings' inner_params): "heads", the three output heads
    (model.HEADS), or "after_feature_extractor", everything outside model.FEATURE_EXTRACTOR_FROZEN."""
    if which not in INNER_PARAMS:
        raise ValueError(f"inner_params must be one of {INNER_PARAMS}, got {which!r}")
    if which == "heads":
        return [k for k in params if k.split(".")[0] in HEADS]
    return [k for k in params if k not in FEATURE_EXTRACTOR_FROZEN]


def initial_factors(params: Params, s, per_layer: bool, how: str = "multiples") -> tuple[StepSizes, float, float]:
    """The learned step sizes' initial leaves, one dict per inner step, and (base, unit): what is handed
    to the engine is base * factor (base carries the rule's scale: n_support under `sum`), what is stored
    is unit * factor (per-rule units). Meta-SGD: parameter-shaped; LSLR: one 0-d tensor per tensor.
    how = "multiples": factors start at 1 and alpha / alpha_0 is learned; "values": alpha itself."""
    if how not in STEP_SIZES_AS:
        raise ValueError(f"step_sizes_as must be one of {STEP_SIZES_AS}, got {how!r}")
    rule = inner_rule(s)
    if rule == "minibatch":
        raise ValueError("learned step sizes need a full-batch inner step: set inner_step to 'mean' or 'sum'"
                         " (finetune.step = 'minibatch' has no per-step step size to learn)")
    alpha = float(s.inner_lr)
    multiples = how == "multiples"
    unit = alpha if multiples else 1.0
    start = 1.0 if multiples else alpha
    factors = [{k: (torch.full((), start, dtype=v.dtype, device=v.device) if per_layer
                    else torch.full_like(v, start)) for k, v in params.items()}
               for _ in range(s.inner_steps)]
    return factors, unit * (s.n_support if rule == "sum" else 1), unit


def meta_train(ctx: PretrainContext, *, first_order: bool = False, inner_params: str | None = None,
               step_sizes: str | None = None, step_sizes_as: str = "multiples",
               weights: LossWeights | None = None) -> Pretrained:
    """The meta-training loop (module docstring) of MAML and FOMAML (`first_order`), ANIL (`inner_params`:
    the inner loop adapts head_names(params, inner_params) only) and learned step sizes (`step_sizes`:
    "parameter" for Meta-SGD, "layer" for LSLR; `step_sizes_as` how they are learned).

    The inner step is alpha times the gradient of the mean support loss, of the summed loss (inner_step
    "sum": alpha * n_support on the mean), or an epoch of mini-batches of `inner_batch_size` windows
    ("minibatch"; the harness resolves "finetune" to the rule it follows: settings_for_pretraining)."""
    weights = ctx.weights if weights is None else weights
    s, data, rng = ctx.settings, ctx.data, ctx.rng()
    cfg = meta_config(s, first_order)
    outer = _get(s, "outer", "adam")
    learner, factors, unit = _learner(ctx, s, cfg, weights, outer, inner_params, step_sizes, step_sizes_as)
    support = _get(s, "support", "random")
    tasks, left_out = meta_training_tasks(ctx.tasks, data.window, s.n_support, support)
    history, chunks = [], -(-len(tasks) // s.meta_batch)
    for epoch in range(s.meta_epochs):
        order = np.arange(len(tasks)) if outer == "algorithm1" else rng.permutation(len(tasks))
        batches = (task_batch(data, [tasks[i] for i in order[b * s.meta_batch:(b + 1) * s.meta_batch]],
                              s.n_support, s.n_query, rng, support, cfg.inner_batch)
                   for b in range(chunks))

        def tick(b, epoch=epoch):  # counted in meta-batches (chunks) so the bar moves
            ctx.progress(f"meta-batch (epoch {epoch + 1}/{s.meta_epochs})", epoch * chunks + b + 1, s.meta_epochs * chunks)

        if outer == "algorithm1":
            history.append(learner.step_sum(batches, tick) / len(tasks))
        else:
            losses = []
            for b, batch in enumerate(batches):
                losses.append(learner.step(batch) / batch.x_support.shape[0])
                tick(b)
            history.append(float(np.mean(losses)))
    params = learner.state()
    buffers = population_stats(params, ctx.buffers, data, ctx.tasks, s.bn_stat_windows, rng)
    info = {"meta_epochs": s.meta_epochs, "query_loss": history, **({"inner_params": inner_params} if inner_params else {}),
            **left_out}
    if factors:
        _store_step_sizes(learner.step_size_state(), unit, float(s.inner_lr), buffers, info)
    return Pretrained(params, buffers, info)


def _learner(ctx: PretrainContext, s, cfg: engine.MetaConfig, weights: LossWeights, outer: str,
             inner_params: str | None, step_sizes: str | None, step_sizes_as: str):
    """engine.MetaLearner at a seeded initialisation, with what the method hands its inner loop; and
    (the learned factors' initial values or None, their unit)."""
    init = model.init_params(ctx.model, ctx.generator(), device=ctx.device)
    if step_sizes:
        factors, base, unit = initial_factors(init, s, step_sizes == "layer", step_sizes_as)
        return engine.MetaLearner(init, ctx.buffers, cfg, meta_lr=s.meta_lr, weights=weights, outer=outer,
                                  step_sizes=factors, step_size_scale=base), factors, unit
    names = head_names(init, inner_params) if inner_params else None
    if names is not None and cfg.inner_batch is None:
        # ANIL's inner loop as constant step sizes on the heads' names only (the engine's step_sizes
        # path; fused, it computes the trunk's features once per task); a mini-batch inner step goes
        # through `trainable` (the per-task loop). The parameters' dtype: a float32 alpha would round a
        # float64 run's.
        like = init[names[0]]
        fixed = [dict.fromkeys(names, torch.tensor(cfg.inner_lr, dtype=like.dtype, device=like.device))] * s.inner_steps
        return engine.MetaLearner(init, ctx.buffers, cfg, meta_lr=s.meta_lr, weights=weights, outer=outer,
                                  step_sizes=fixed, learn_step_sizes=False), None, 1.0
    return engine.MetaLearner(init, ctx.buffers, cfg, meta_lr=s.meta_lr, weights=weights, outer=outer,
                              trainable=names), None, 1.0


def _store_step_sizes(learned: StepSizes, unit: float, alpha: float, buffers: dict, info: dict) -> None:
    """The learned step sizes into the artifact's buffers (per-rule units) and how far they moved from
    alpha_0, per inner step (mean and range of alpha / alpha_0) into its info."""
    for j, step in enumerate(learned):
        for k, f in step.items():
            buffers[f"step_size/{j}/{k}"] = (unit * f).detach().clone()
    ratios = [torch.cat([(unit * f).detach().reshape(-1) for f in step.values()]) / alpha for step in learned]
    info["step_size_ratio"] = [{"mean": float(r.mean()), "min": float(r.min()), "max": float(r.max())} for r in ratios]


def meta_pretrain(ctx: PretrainContext, first_order: bool, weights: LossWeights | None = None) -> Pretrained:
    """MAML (or first-order MAML) meta-training: meta_train with every parameter adapted."""
    return meta_train(ctx, first_order=first_order, weights=weights)


def refuse_minibatch_for_learned_steps(settings: MetaSettings) -> None:
    """Learned step sizes (Meta-SGD, LSLR) belong to full-batch inner steps (engine.metagrad); the
    resolver names the section before the key."""
    if settings.inner_step == "minibatch":
        raise ConfigError("inner_step: learned step sizes are meta-learned for full-batch inner steps, and the"
                          " inner step resolves to 'minibatch' (finetune.step); set inner_step to 'mean' or 'sum'")


# The settings of before the typed sections, as dicts: what plugins written against them import.
MAML_DEFAULTS = MetaSettings().to_dict()
