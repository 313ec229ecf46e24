"""SGD fine-tuning of many calibration sets at once: fused_finetune_many.

The sets are zero-padded into one batch (pad_batch) with loss weights 1/n_b on their real rows, and
every update is one _per_task_forward_and_grads for all of them, by any of method.FineTuning's step
rules (full batch on the mean or the summed loss, or an epoch of mini-batches), optionally with
per-parameter step sizes.
"""
from __future__ import annotations

from collections.abc import Collection, Sequence

import numpy as np
import torch
from torch import Tensor

from fewshotgait.engine.fused.folding import batch_stats, prepare
from fewshotgait.engine.fused.gradients import _per_task_forward_and_grads
from fewshotgait.engine.fused.layout import Dims, step_size_list, step_sizes_at
from fewshotgait.model import Buffers, Labels, LossWeights, Params


# ---------------------------------------------------------------------------------------------
# Fine-tuning many calibration sets at once
# ---------------------------------------------------------------------------------------------


def pad_batch(xs: Sequence[Tensor], ys: Sequence[Labels]) -> tuple[Tensor, Labels, Tensor]:
    """Stack sets of different sizes: zero-padded windows and weights 1/N_b on real rows, 0 else."""
    n_max = max(len(x) for x in xs)
    B = len(xs)
    x0 = xs[0]
    X = x0.new_zeros(B, n_max, *x0.shape[1:])
    w = x0.new_zeros(B, n_max)
    mode = torch.zeros(B, n_max, dtype=ys[0].mode.dtype, device=x0.device)
    phase = torch.zeros(B, n_max, dtype=ys[0].phase.dtype, device=x0.device)
    incline = x0.new_zeros(B, n_max)
    for b, (x, y) in enumerate(zip(xs, ys)):
        n = len(x)
        X[b, :n] = x
        w[b, :n] = 1.0 / n
        mode[b, :n], phase[b, :n], incline[b, :n] = y.mode, y.phase, y.incline
    return X, Labels(mode, phase, incline), w


def _adapted_names(params: Params, trainable: Collection[str] | None, step_sizes) -> set[str]:
    """The names fused_finetune_many moves: those with step sizes (which must lie in `trainable` when
    it is given), else `trainable`, else every parameter."""
    if step_sizes is not None:
        names = set().union(*(set(sizes) for sizes in step_size_list(step_sizes)))
        if trainable is not None and names - set(trainable):
            raise ValueError(f"step sizes for names outside trainable: {sorted(names - set(trainable))}")
        return names
    return set(params) if trainable is None else set(trainable)


def _minibatch_weights(w: Tensor, epoch_batches: Sequence[Sequence], u: int,
                       sizes: Sequence[int]) -> tuple[Tensor, Tensor]:
    """Loss weights of update u of an epoch (1/len on the chosen rows of each set) and which sets take
    it: an exhausted set keeps valid weights and its update is masked off."""
    B = w.shape[0]
    wu = w.clone()
    active = torch.zeros(B, device=w.device)
    for b in range(B):
        if u < len(epoch_batches[b]):
            chosen = np.asarray(epoch_batches[b][u], dtype=np.int64)  # checked on the host: no sync
            if len(chosen) and int(chosen.max()) >= sizes[b]:
                raise ValueError(f"mini-batch index {int(chosen.max())} beyond set {b} of {sizes[b]} windows")
            idx = torch.as_tensor(chosen, device=w.device)
            wu[b] = 0
            wu[b, idx] = 1.0 / len(idx)
            active[b] = 1
    return wu, active


@torch.no_grad()
def fused_finetune_many(params: Params, buffers: Buffers, xs: Sequence[Tensor], ys: Sequence[Labels], lr: float,
                        steps: int, *, bn_stats: str = "running", trainable: Collection[str] | None = None,
                        weights: LossWeights = LossWeights(), step: str = "mean",
                        batches: Sequence[Sequence[Sequence]] | None = None,
                        step_sizes=None) -> list[list[tuple[Params, object]]]:
    """SGD on each calibration set (x_b, y_b); for every set the (params, bn_stats) after 0..steps steps.

    bn_stats (as method.FineTuning.bn_stats) "running": BatchNorm uses buffers' running statistics
    throughout; "calibration": every update uses the calibration set's batch statistics at the
    current params (differentiated), and the returned statistics are those (exactly what engine.finetune_trajectory with bn_stats="batch"
    followed by model.bn_batch_stats gives). step (method.FineTuning): "mean" one full-batch update
    on the mean loss; "sum" on the summed loss (lr * n_b for a set of n_b windows); "minibatch" one
    epoch of updates on the mean loss of the index arrays batches[b][epoch] (BatchNorm "calibration"
    still normalises with the whole set's statistics).
    step_sizes (a dict name -> tensor broadcastable to the parameter, or a list of them indexed by
    step, the last repeating: step_sizes_at), when given, scale lr per name: the update of name k at
    step j is lr * step_sizes_j[k] (times n_b under "sum") times its gradient, for the names of
    step_sizes_j only (those must be in `trainable` when it is given)."""
    d = Dims(params)
    trainable = _adapted_names(params, trainable, step_sizes)
    X, Y, w = pad_batch(xs, ys)
    B = X.shape[0]
    xt, w, moments = prepare(X, buffers, d, w, bn_stats == "calibration")
    stats = "batch" if bn_stats == "calibration" else (buffers["bn_mean"], buffers["bn_var"])
    current = {k: v.detach().unsqueeze(0).expand(B, *v.shape) for k, v in params.items()}
    frozen = dict(current)
    out: list[list] = [[] for _ in range(B)]

    def record(p):
        if bn_stats == "calibration":
            mean, var = batch_stats(p["conv.weight"], p["conv.bias"], *moments)
        for b in range(B):
            # Names outside `trainable` are the input tensors themselves (as finetune_trajectory).
            pb = {k: (p[k][b] if k in trainable and p[k] is not frozen[k] else params[k]) for k in params}
            out[b].append((pb, (mean[b], var[b]) if bn_stats == "calibration" else "running"))

    def per_set(v: Tensor, like: Tensor) -> Tensor:  # (B,) -> broadcastable against a (B, ...) tensor
        return v.to(like.dtype).view(B, *([1] * (like.dim() - 1)))

    def update(p, weights_now, scale=None, active=None, sizes=None):
        _, g, _ = _per_task_forward_and_grads(p, buffers, xt, Y, weights_now, moments, stats, weights, d, trainable)
        new = {}
        for k, v in p.items():
            if k not in trainable or (sizes is not None and k not in sizes):
                new[k] = v
            elif sizes is not None:  # per-name step sizes: lr * size (* n_b for "sum")
                a = lr * sizes[k].to(dtype=v.dtype, device=v.device)
                moved = v - (a * per_set(scale, v) if scale is not None else a) * g[k]
                new[k] = moved if active is None else torch.where(per_set(active, v).bool(), moved, v)
            elif scale is None and active is None:
                new[k] = torch.add(v, g[k], alpha=-lr)
            else:
                moved = v - (lr * per_set(scale, v)) * g[k] if scale is not None else torch.add(v, g[k], alpha=-lr)
                new[k] = moved if active is None else torch.where(per_set(active, v).bool(), moved, v)
        return new

    def sizes_of(j):
        return None if step_sizes is None else {k: torch.as_tensor(v) for k, v in step_sizes_at(step_sizes, j).items()}

    record(current)
    if step == "minibatch":
        if batches is None or len(batches) != B:
            raise ValueError("step='minibatch' needs the index arrays of every set's mini-batches")
        sizes = [len(x) for x in xs]
        for epoch in range(steps):
            updates = max(len(batches[b][epoch]) for b in range(B))
            for u in range(updates):
                wu, active = _minibatch_weights(w, [batches[b][epoch] for b in range(B)], u, sizes)
                current = update(current, wu, active=active, sizes=sizes_of(epoch))
            record(current)
    else:
        scale = torch.tensor([float(len(x)) for x in xs], device=X.device) if step == "sum" else None
        for j in range(steps):
            current = update(current, w, scale=scale, sizes=sizes_of(j))
            record(current)
    return out
