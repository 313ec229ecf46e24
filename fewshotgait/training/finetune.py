"""SGD fine-tuning into Predictors: every calibration set at once on the folded fast path
(fewshotgait.engine.fused), or one plain-autograd reference per set; the step rule, BatchNorm
statistics and loss weights as method.FineTuning says; learned step sizes (Meta-SGD, LSLR) too."""
from __future__ import annotations

import dataclasses
from collections import Counter
from collections.abc import Collection

import numpy as np
import torch

from fewshotgait import model
from fewshotgait.engine import fused
from fewshotgait.engine import metagrad as engine
from fewshotgait.model import LossWeights
from fewshotgait.training.interface import Calibration, FineTuning, Predictor, Pretrained

StepSizes = list[dict]


#: finetune_many calls by the path they took: "fused" (fewshotgait.engine.fused) or "reference" (one
#: finetune_reference per set, where fused.supports refuses the parameters). The fallback is silent
#: by design; tests that compare the two paths read this, so that a fallback fails them instead of
#: comparing the reference with itself.
FINETUNE_PATHS: Counter[str] = Counter()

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
