"""Per-task losses and hand-written gradients of a batch of tasks, and loss_and_grad.

shared_forward_and_grads at parameters all tasks share (the big GEMMs common to all tasks, the
features-weight gradient left as its low-rank pieces dM, dc); _per_task_forward_and_grads and
_rows_forward_and_grads at per-task parameters (dense, or the features weight in the rows
layout). The meta-gradients, fine-tuning and loss_and_grad (one batch, a supervised step) use them.
"""
from __future__ import annotations

from collections.abc import Collection

import torch
from torch import Tensor

from fewshotgait.engine.fused.band import _window_patches, convT_dense, convT_rows, corr_dense, features_grad_rows
from fewshotgait.engine.fused.folding import (effective, first_layer_param_grads, fold_M, prepare, unfold_M_grad,
                                              unfold_w1)
from fewshotgait.engine.fused.heads import heads_backward, heads_forward, task_losses
from fewshotgait.engine.fused.layout import Dims, rows_sum
from fewshotgait.model import Buffers, Labels, LossWeights, Params


# ---------------------------------------------------------------------------------------------
# Forward, loss and per-task gradients for a batch of tasks sharing parameters
# ---------------------------------------------------------------------------------------------


def shared_forward_and_grads(p: Params, buffers: Buffers, xt: Tensor, y: Labels, w: Tensor, moments,
                             stats, lw: LossWeights, d: Dims, U: Tensor | None = None):
    """Per-task losses and gradients at SHARED params p (no task dim) for B tasks.

    Returns losses (B,), grads (per task, B-leading, for every parameter except the features
    weight), and the low-rank pieces of the features-weight gradient: dM (B, H, C*k), dc (B, H),
    with the FirstLayer fl (dW1_b = corr(dM_b, fl.E_b) + dc_b q_b^T over every l).
    Differentiable with respect to p (second order) when p requires grad.
    """
    B = xt.shape[0]
    eps = buffers["bn_eps"]
    fl = effective(p, B, eps, stats, moments)
    U = unfold_w1(p["features.weight"], d) if U is None else U
    W1sum = p["features.weight"].view(d.H, d.F, d.L).sum(-1)  # (H, F)
    M = fold_M(U, fl.E, d)
    c = p["features.bias"] + fl.q @ W1sum.transpose(0, 1)  # (B, H)
    hp = torch.baddbmm(c.unsqueeze(1), xt, M.transpose(1, 2))
    f = heads_forward(torch.relu(hp), p)
    losses, aux = task_losses(f, y, w, lw)
    dh, g = heads_backward(f, aux, p, y, w, lw)
    delta = dh * (hp > 0)
    dM = torch.bmm(delta.transpose(1, 2), xt)  # (B, H, C*k)
    dc = delta.sum(1)  # (B, H)
    dE = unfold_M_grad(U, dM, d)
    dq = dc @ W1sum
    g.update(first_layer_param_grads(fl, dE, dq, moments))
    g["features.bias"] = dc
    return losses, g, dM, dc, fl


def _features_forward_and_back(xt: Tensor, M: Tensor, c: Tensor, p: Params, y: Labels, w: Tensor, lw: LossWeights):
    """From the folded first layer (M, c) of every task: the task losses, the heads' gradients plus
    features.bias's, and dM, dc (the pre-activation gradient's products that the first-layer
    gradients are made of), at per-task params p."""
    hp = torch.baddbmm(c.unsqueeze(1), xt, M.transpose(1, 2))
    f = heads_forward(torch.relu(hp), p)
    losses, aux = task_losses(f, y, w, lw)
    dh, g = heads_backward(f, aux, p, y, w, lw)
    delta = dh * (hp > 0)
    dM = torch.bmm(delta.transpose(1, 2), xt)
    dc = delta.sum(1)
    g["features.bias"] = dc
    return losses, g, dM, dc


def _per_task_forward_and_grads(p: Params, buffers: Buffers, xt, y, w, moments, stats, lw, d: Dims,
                                trainable: Collection[str]):
    """Losses and gradients at PER-TASK params p (every tensor B-leading; dense features weight)."""
    B = xt.shape[0]
    eps = buffers["bn_eps"]
    fl = effective(p, B, eps, stats, moments)
    W1 = p["features.weight"]  # (B, H, F*L)
    W1sum = W1.view(B, d.H, d.F, d.L).sum(-1)  # (B, H, F)
    M = convT_dense(W1, fl.E, d)
    c = p["features.bias"] + torch.bmm(W1sum, fl.q.unsqueeze(-1)).squeeze(-1)
    losses, g, dM, dc = _features_forward_and_back(xt, M, c, p, y, w, lw)
    if "features.weight" in trainable:
        gw = corr_dense(dM, fl.E, d)
        gw.view(B, d.H, d.F, d.L).add_((dc[:, :, None] * fl.q[:, None, :]).unsqueeze(-1))
        g["features.weight"] = gw
    if trainable & {"conv.weight", "conv.bias", "bn.weight", "bn.bias"}:
        # dE[f,c,t] = sum_{j,l} W1[j,f,l] dM[j,c,l+t]
        u = dM.view(B, d.H, d.C, d.k).unfold(-1, d.K, 1)  # (B, H, C, L, K)
        dE = torch.einsum("bjfl,bjclt->bfct", W1.view(B, d.H, d.F, d.L), u)
        dq = torch.bmm(dc.unsqueeze(1), W1sum).squeeze(1)
        g.update(first_layer_param_grads(fl, dE, dq, moments))
    return losses, g, fl


def _rows_forward_and_grads(p: Params, buffers: Buffers, xt, y, w, moments, stats, lw, d: Dims,
                            trainable: Collection[str]):
    """_per_task_forward_and_grads with the features weight (and its gradient) in the rows layout."""
    B = xt.shape[0]
    fl = effective(p, B, buffers["bn_eps"], stats, moments)
    R = p["features.weight"]  # (B, F, H*L)
    W1sum = rows_sum(R, d)  # (B, H, F)
    M = convT_rows(R, fl.E, d)
    c = p["features.bias"] + torch.bmm(W1sum, fl.q.unsqueeze(-1)).squeeze(-1)
    losses, g, dM, dc = _features_forward_and_back(xt, M, c, p, y, w, lw)
    first = bool(trainable & {"conv.weight", "conv.bias", "bn.weight", "bn.bias"})
    patches = _window_patches(dM, d) if first or "features.weight" in trainable else None
    if "features.weight" in trainable:
        g["features.weight"] = features_grad_rows(dM, dc, fl, d, patches)
    if first:
        dE = torch.bmm(R, patches.transpose(1, 2)).view(B, d.F, d.C, d.K)  # sum_{j,l} W1[j,f,l] dM[j,c,l+t]
        dq = torch.bmm(dc.unsqueeze(1), W1sum).squeeze(1)
        g.update(first_layer_param_grads(fl, dE, dq, moments))
    return losses, g, fl


@torch.no_grad()
def loss_and_grad(params: Params, buffers: Buffers, x: Tensor, y: Labels, weights: LossWeights = LossWeights(),
                  bn_stats="batch") -> tuple[Tensor, Params]:
    """model.loss(params, buffers, x, y, weights, bn_stats) and its gradient (a dict like params),
    e.g. for a supervised training step. bn_stats: "batch", "running" or (mean, var)."""
    d = Dims(params)
    X, Y = x.unsqueeze(0), Labels(*(t.unsqueeze(0) for t in y))
    xt, w, moments = prepare(X, buffers, d, None, isinstance(bn_stats, str) and bn_stats == "batch")
    if isinstance(bn_stats, str):
        stats = "batch" if bn_stats == "batch" else (buffers["bn_mean"], buffers["bn_var"])
    else:
        stats = bn_stats
    p1 = {k: v.detach().unsqueeze(0) for k, v in params.items()}
    losses, g, _ = _per_task_forward_and_grads(p1, buffers, xt, Y, w, moments, stats, weights, d, set(params))
    return losses[0], {k: g[k][0] for k in params}
