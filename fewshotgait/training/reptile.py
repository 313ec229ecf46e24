"""Reptile (Nichol et al., 2018): k SGD steps on each task's support set (finetune_many), no query,
then theta <- theta + epsilon * mean_i(theta'_i - theta); no meta-gradient."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import torch

from fewshotgait import model
from fewshotgait.model import LossWeights, Params
from fewshotgait.settings import Settings, setting
from fewshotgait.training.batches import meta_training_tasks, population_stats, support_ends, windows_and_labels
from fewshotgait.training.finetune import finetune_many
from fewshotgait.training.interface import Calibration, FineTuning, PretrainContext, Pretrained
from fewshotgait.training.meta import INNER_STEPS, SUPPORTS, MetaSettings, inner_rule, resolved_inner_step


@dataclass(frozen=True)
class ReptileSettings(Settings):
    """Reptile (Nichol, Achiam, Schulman, 2018, arXiv:1803.02999): k SGD steps on one task's data, no query
    split, theta <- theta + epsilon * mean_i(theta'_i - theta) over a meta-batch."""

    meta_epochs: int = setting(200, affects="pretraining", at_least=0, inherit="meta_epochs",
                               source="this package's MAML budget (each meta-epoch visits every task)")
    meta_batch: int = setting(5, affects="pretraining", at_least=1, inherit="meta_batch",
                              source="the Reptile paper's tasks per outer update (Nichol et al. 2018, Table 3 / App. A)")
    inner_steps: int = setting(5, affects="pretraining", at_least=1, inherit="inner_steps",
                               source="the Reptile paper's k for Omniglot (5; Mini-ImageNet 8)")
    # The inner SGD step size: this package's inner-fold MAML alpha (per summed-loss step under `sum`). The
    # paper's inner optimiser is Adam at 1e-3 on mini-batches of 10 images: different in kind.
    inner_lr: float = setting(MetaSettings.inner_lr, affects="pretraining", source="MAML's alpha (training.meta)")
    # epsilon, the outer step: the paper's 1, annealed linearly to `meta_lr_final` (the paper's 0) over all
    # outer updates. `tune.parameter = meta_lr` tunes its initial value.
    meta_lr: float = setting(1.0, affects="pretraining", source="the Reptile paper's epsilon of 1")
    meta_lr_final: float = setting(0.0, affects="pretraining", source="the Reptile paper's annealing to 0")
    # Each task's support set: n_support windows drawn as maml.support ("contiguous": one segment of
    # consecutive windows, what a deployed model is fine-tuned on; "random"). No query set (Reptile has none).
    n_support: int = setting(MetaSettings.n_support, affects="pretraining", at_least=1,
                             source="MAML's n, the paper's n = 80 (Sec. IV-C)")
    support: str = setting("contiguous", source='this package\'s reading (docs/PROTOCOL.md "MAML\'s meta-training"): as MAML\'s, what a deployed model is fine-tuned on', affects="pretraining", choices=SUPPORTS)
    # The inner step: "finetune" follows [finetune] step (mean, sum or minibatch), as MAML's does.
    inner_step: str = setting("finetune", source='this package\'s reading (docs/PROTOCOL.md "MAML\'s meta-training"): as MAML\'s, the fine-tuning step', affects="pretraining", choices=INNER_STEPS)
    bn_stat_windows: int = setting(MetaSettings.bn_stat_windows, source='assumption (docs/PROTOCOL.md "Defaults without a source of their own"): as MAML\'s', affects="pretraining", at_least=1,
                                   inherit="bn_stat_windows")
    # Derived, never set: finetune.batch_size where the inner step resolves to "minibatch".
    inner_batch_size: int | None = setting(None, affects="pretraining", settable=False)

    def for_pretraining(self, finetune) -> ReptileSettings:
        rule, batch = resolved_inner_step(self.inner_step, self.n_support, finetune)
        return dataclasses.replace(self, inner_step=rule, inner_batch_size=batch)


def reptile_epsilon(s: dict, update: int, total: int) -> float:
    """The outer step at update `update` of `total`: linear from meta_lr to meta_lr_final (the paper's
    frac_done schedule)."""
    done = update / total
    return (1 - done) * s.meta_lr + done * s.meta_lr_final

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
    usable, left_out = meta_training_tasks(ctx.tasks, data.window, s.n_support, s.support, query=False)
    chunks = -(-len(usable) // s.meta_batch)
    total, history = s.meta_epochs * chunks, []
    for epoch in range(s.meta_epochs):
        order = rng.permutation(len(usable))
        moved = []
        for b in range(chunks):
            tasks = [usable[i] for i in order[b * s.meta_batch:(b + 1) * s.meta_batch]]
            calibrations = [Calibration(*windows_and_labels(data, support_ends(t, data.window, s.n_support, s.support, rng)))
                            for t in tasks]
            ft = FineTuning(step=inner_rule(s), batch_size=getattr(s, "inner_batch_size", None) or s.n_support,
                            bn_stats="calibration", weights=weights, seed=int(rng.integers(2**31)))
            runs = finetune_many(Pretrained(theta, ctx.buffers), calibrations, s.inner_steps, s.inner_lr, ft)
            adapted = [run[-1].params for run in runs]
            epsilon = reptile_epsilon(s, epoch * chunks + b, total)
            moved.append(float(torch.stack([_norm(a, theta) for a in adapted]).mean()))
            theta = reptile_update(theta, adapted, epsilon)
            ctx.progress(f"meta-batch (epoch {epoch + 1}/{s.meta_epochs})", epoch * chunks + b + 1, total)
        history.append(float(np.mean(moved)))
    buffers = population_stats(theta, ctx.buffers, data, ctx.tasks, s.bn_stat_windows, rng)
    # inner_distance: mean |theta'_i - theta| (all parameters, L2) per epoch, how far the inner loop moves.
    return Pretrained({k: v.detach().clone() for k, v in theta.items()}, buffers,
                      {"meta_epochs": s.meta_epochs, "inner_distance": history, **left_out})

def _norm(a: Params, b: Params) -> torch.Tensor:
    return torch.sqrt(sum(((a[k] - b[k]) ** 2).sum() for k in a))


# The settings of before the typed sections, as a dict (plugins and scripts written against it).
REPTILE_DEFAULTS = ReptileSettings().to_dict()
