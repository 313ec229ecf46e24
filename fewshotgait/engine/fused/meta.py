"""The MAML / FOMAML meta-gradient of a meta-batch, all tasks at once.

fused_meta_loss_and_grad: one inner step, the adapted features weight reached through the band
operator (never formed). fused_meta_loss_and_grad_steps and the _fused_steps family: N inner steps
with step sizes per step and per parameter (and their gradients), any adapted subset, heads only
(ANIL) included; engine.metagrad.meta_loss_and_grad calls them when MetaConfig.fused applies.
"""
from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

from fewshotgait.engine.fused.band import apply_band, band_operator, convT_rows, features_grad_rows
from fewshotgait.engine.fused.folding import FirstLayer, effective, fold_M, prepare, unfold_w1
from fewshotgait.engine.fused.gradients import _rows_forward_and_grads, shared_forward_and_grads
from fewshotgait.engine.fused.heads import heads_backward, heads_forward, task_losses
from fewshotgait.engine.fused.layout import HEAD_NAMES, PARAM_NAMES, Dims, _valid_taps, from_rows, rows_sum, to_rows
from fewshotgait.model import Buffers, Labels, LossWeights, Params


# ---------------------------------------------------------------------------------------------
# MAML / FOMAML meta-gradient, all tasks of a meta-batch at once
# ---------------------------------------------------------------------------------------------


def fused_meta_loss_and_grad(params: Params, buffers: Buffers, tasks, lr: float, first_order: bool,
                             weights: LossWeights = LossWeights(), query_bn: str = "own") -> tuple[Tensor, Params]:
    """sum_i L_qry(theta'_i), theta'_i = theta - lr * grad L_spt,i(theta), and its gradient.

    One inner SGD step; BatchNorm with the support's batch statistics in the inner step, and in the
    outer loss the query's own (query_bn = "own") or the support's at theta'_i ("support": the support's
    patch moments through the adapted conv weight, differentiated), as
    engine.metagrad.meta_loss_and_grad with MetaConfig(inner_steps=1, query_bn=query_bn).
    """
    if query_bn not in ("own", "support"):
        raise ValueError(f"query_bn must be 'own' or 'support', got {query_bn!r}")
    d = Dims(params)
    B = tasks.x_support.shape[0]
    theta = {k: v.detach().requires_grad_(True) for k, v in params.items()}
    with torch.enable_grad():
        xs, ws, mom_s = prepare(tasks.x_support, buffers, d, None, True)
        xq, wq, mom_q = prepare(tasks.x_query, buffers, d, None, query_bn == "own")
        U = unfold_w1(theta["features.weight"], d)
        if first_order:
            with torch.no_grad():
                _, g, dM, dc, fl = shared_forward_and_grads(theta, buffers, xs, tasks.y_support, ws, mom_s,
                                                            "batch", weights, d, U.detach())
        else:
            _, g, dM, dc, fl = shared_forward_and_grads(theta, buffers, xs, tasks.y_support, ws, mom_s,
                                                        "batch", weights, d, U)
        adapted = {k: theta[k] - lr * g[k] for k in PARAM_NAMES if k != "features.weight"}
        E_in, q_in = fl.E, fl.q
        # The query at theta'_i: E'', q'' from the adapted conv/BN and the moments of the set whose
        # statistics normalise it (BatchNorm statistics are linear/quadratic in the conv weight).
        eps = buffers["bn_eps"]
        flq = effective(adapted, B, eps, "batch", mom_q if query_bn == "own" else mom_s)
        W1sum = theta["features.weight"].view(d.H, d.F, d.L).sum(-1)
        # M'_i = convT(W1 - lr*G_i, E''_i), G_i = corr(dM_i, E_i) + dc_i q_i (every l).
        Kop = band_operator(E_in, flq.E, d)  # y -> convT(corr(y, E_i), E''_i)
        J = _valid_taps(d.k, d.K, xq)
        v = torch.einsum("bf,bfct,tu->bcu", q_in, flq.E, J).reshape(B, d.D)
        M = fold_M(U, flq.E, d) - lr * (apply_band(dM, Kop, d) + dc[:, :, None] * v[:, None, :])
        S = (dM.view(B, d.H, d.C, d.k) @ J.transpose(0, 1)).reshape(B, d.H, d.C * d.K)  # sum_l dM[., l + t]
        G_sum = torch.bmm(S, E_in.reshape(B, d.F, -1).transpose(1, 2)) + d.L * dc[:, :, None] * q_in[:, None, :]
        W1sum_q = W1sum - lr * G_sum  # (B, H, F)
        c = adapted["features.bias"] + torch.bmm(W1sum_q, flq.q.unsqueeze(-1)).squeeze(-1)
        hp = torch.baddbmm(c.unsqueeze(1), xq, M.transpose(1, 2))
        f = heads_forward(torch.relu(hp), adapted)
        losses, _ = task_losses(f, tasks.y_query, wq, weights)
        total = losses.sum()
        names = list(theta)
        grads = torch.autograd.grad(total, [theta[k] for k in names], allow_unused=True)
    out = {k: (gk if gk is not None else torch.zeros_like(theta[k])) for k, gk in zip(names, grads)}
    return total.detach(), out


# ---------------------------------------------------------------------------------------------
# N inner steps, step sizes per step and per parameter, any adapted subset
# ---------------------------------------------------------------------------------------------


def _shared_trunk_features(p: Params, fl: FirstLayer, xt: Tensor, d: Dims) -> Tensor:
    """Pre-activation features (B, N, H) at SHARED first-layer params p, per-task BatchNorm fl."""
    W1sum = p["features.weight"].view(d.H, d.F, d.L).sum(-1)
    M = fold_M(unfold_w1(p["features.weight"], d), fl.E, d)
    c = p["features.bias"] + fl.q @ W1sum.transpose(0, 1)
    return torch.baddbmm(c.unsqueeze(1), xt, M.transpose(1, 2))


def _rows_features(p: Params, fl: FirstLayer, xt: Tensor, d: Dims) -> Tensor:
    """Pre-activation features (B, N, H) at PER-TASK params p, features weight in rows layout."""
    M = convT_rows(p["features.weight"], fl.E, d)
    c = p["features.bias"] + torch.bmm(rows_sum(p["features.weight"], d), fl.q.unsqueeze(-1)).squeeze(-1)
    return torch.baddbmm(c.unsqueeze(1), xt, M.transpose(1, 2))


def _per_task(p: Params, shared: Params, B: int) -> Params:
    """Every tensor of p with the task dim leading (a view of one still as in `shared`)."""
    return {k: v if v.dim() > shared[k].dim() else v.expand(B, *v.shape) for k, v in p.items()}


def _step(v: Tensor, a, g: Tensor) -> Tensor:
    """v - a * g (one fused op for a float a)."""
    return torch.add(v, g, alpha=-a) if isinstance(a, float) else v - a * g


# Tasks per call of the N-step path: from the second step each task holds its own features weight
# (H x F*L, 1.5 MB in float32 for the default model), and on the shared 2-core machine the engine was
# developed on, a meta-batch of 32 at once ran slower than chunks of 4-8 (second order ~1.2x, first
# order ~1.2-1.5x; the working set falls out of cache). Results are sums over chunks either way.
STEP_CHUNK = 8


def fused_meta_loss_and_grad_steps(params: Params, buffers: Buffers, tasks, step_sizes: Sequence[dict],
                                   first_order: bool, weights: LossWeights = LossWeights(), query_bn: str = "own",
                                   step_size_grads: bool = True,
                                   chunk: int = STEP_CHUNK) -> tuple[Tensor, Params, list[dict] | None]:
    """_fused_steps (below) over the meta-batch in chunks of `chunk` tasks, summed."""
    B = tasks.x_support.shape[0]
    total, grads, lr_grads = None, None, None
    for start in range(0, B, chunk):
        part = type(tasks)(*(_task_slice(f, start, start + chunk) for f in tasks))
        t, g, lg = _fused_steps(params, buffers, part, step_sizes, first_order, weights, query_bn, step_size_grads)
        if total is None:
            total, grads, lr_grads = t, g, lg
        else:
            total = total + t
            grads = {k: grads[k] + g[k] for k in grads}
            if lg is not None:
                lr_grads = [{k: a[k] + b[k] for k in a} for a, b in zip(lr_grads, lg)]
    return total, grads, lr_grads


def _task_slice(field, start: int, stop: int):
    return Labels(*(t[start:stop] for t in field)) if isinstance(field, Labels) else field[start:stop]


def _step_size_leaves(step_sizes: Sequence[dict], like: Tensor, step_size_grads: bool, first_order: bool) -> list[dict]:
    """Step sizes as _fused_steps uses them: floats as they are (MAML's alpha), else tensors of the
    parameters' dtype, leaves with a gradient for second order."""
    return [{k: (a if isinstance(a, float) and not step_size_grads else
                 torch.as_tensor(a, dtype=like.dtype, device=like.device).detach().requires_grad_(
                     step_size_grads and not first_order)) for k, a in sizes.items()} for sizes in step_sizes]


def _heads_inner_grad(hs: Tensor, pb: Params, y: Labels, w: Tensor, weights: LossWeights) -> Params:
    """The support-loss gradient of the heads on fixed trunk features hs (ANIL's inner step)."""
    f = heads_forward(hs, pb)
    _, aux = task_losses(f, y, w, weights)
    _, g = heads_backward(f, aux, pb, y, w, weights)
    return g


def _first_order_step_size_grads(lrs: list[dict], inner_grads: list[Params], gq: Params, heads_only: bool,
                                 d: Dims) -> list[dict]:
    """d/da_j[k] of the first-order objective: -sum(g_j[k] * dL_qry/dtheta'_N[k]) reduced to a_j[k]'s shape."""
    lr_grads = []
    for sizes, g in zip(lrs, inner_grads):
        out = {}
        for k in sizes:
            prod = -(g[k] * gq[k]).sum(0)
            if k == "features.weight" and not heads_only:
                prod = from_rows(prod, d)
            out[k] = prod.sum_to_size(sizes[k].shape)
        lr_grads.append(out)
    return lr_grads


def _fused_steps(params: Params, buffers: Buffers, tasks, step_sizes: Sequence[dict], first_order: bool,
                 weights: LossWeights, query_bn: str, step_size_grads: bool) -> tuple[Tensor, Params, list[dict] | None]:
    """sum_i L_qry(theta'_N,i) and its gradients with respect to theta and (step_size_grads) every step
    size, for len(step_sizes) inner steps theta'_{j+1}[k] = theta'_j[k] - a_j[k] * dL_spt/dtheta'_j[k]
    over the names k of step_sizes[j] (a_j[k]: a float, a 0-d tensor or one broadcastable to the
    parameter), as engine.metagrad.meta_loss_and_grad(step_sizes=...) computes by the per-task loop.

    Step 1 is at the shared theta: shared_forward_and_grads, the big GEMMs common to all tasks. From
    step 2 every adapted tensor is per task: _rows_forward_and_grads (each task's features weight in
    the rows layout). When only the heads adapt (ANIL), the trunk's features of the support and of the query are
    computed once per task and the inner steps run the heads alone. Second order differentiates the
    hand-written inner gradients with autograd; first order is hand-written throughout: the inner
    gradients g_j are constants, theta'_N = theta - sum_j a_j * g_j, so the meta-gradient is the summed
    query gradient at theta'_N and d/da_j[k] = -sum (g_j[k] * dL_qry/dtheta'_N[k]) reduced to a_j[k]'s shape.
    """
    if query_bn not in ("own", "support"):
        raise ValueError(f"query_bn must be 'own' or 'support', got {query_bn!r}")
    if len(step_sizes) == 0:
        raise ValueError("the fused inner loop needs at least one step")
    d = Dims(params)
    B = tasks.x_support.shape[0]
    like = params["features.weight"]
    eps = buffers["bn_eps"]
    heads_only = all(set(sizes) <= set(HEAD_NAMES) for sizes in step_sizes)
    theta = {k: v.detach().requires_grad_(not first_order) for k, v in params.items()}
    lrs = _step_size_leaves(step_sizes, like, step_size_grads, first_order)

    def rows_size(a):  # a features-weight step size in the rows layout
        if isinstance(a, float) or a.dim() == 0:
            return a
        return to_rows(a.expand(d.H, d.F * d.L), d)

    with torch.enable_grad() if not first_order else torch.no_grad():
        xs, ws, mom_s = prepare(tasks.x_support, buffers, d, None, True)
        xq, wq, mom_q = prepare(tasks.x_query, buffers, d, None, query_bn == "own")
        mom_for_query = mom_q if query_bn == "own" else mom_s
        if heads_only:  # the trunk stays theta: its features once per task
            hs = torch.relu(_shared_trunk_features(theta, effective(theta, B, eps, "batch", mom_s), xs, d))
            base = theta
        else:  # the features weight in the rows layout from here on
            base = {**theta, "features.weight": to_rows(theta["features.weight"], d)}
        p, inner_grads = dict(base), []
        for j, sizes in enumerate(lrs):
            if heads_only:
                g = _heads_inner_grad(hs, _per_task(p, base, B), tasks.y_support, ws, weights)
            elif j == 0:  # shared theta: the GEMMs common to all tasks
                _, g, dM, dc, fl = shared_forward_and_grads(theta, buffers, xs, tasks.y_support, ws, mom_s, "batch",
                                                            weights, d)
                if "features.weight" in sizes:
                    g["features.weight"] = features_grad_rows(dM, dc, fl, d)
            else:
                _, g, _ = _rows_forward_and_grads(_per_task(p, base, B), buffers, xs, tasks.y_support, ws, mom_s,
                                                  "batch", weights, d, set(sizes))
            g = {k: g[k] for k in sizes}
            inner_grads.append(g)
            p = {**p, **{k: _step(p[k], rows_size(a) if k == "features.weight" and not heads_only else a, g[k])
                         for k, a in sizes.items()}}
        pb = _per_task(p, base, B)
        if first_order:  # hand-written query gradient at theta'_N (d theta'_N / d theta = I)
            if heads_only:
                pb = {**pb, "features.weight": to_rows(pb["features.weight"], d)}
            losses, gq, _ = _rows_forward_and_grads(pb, buffers, xq, tasks.y_query, wq, mom_for_query, "batch",
                                                    weights, d, set(params))
            grads = {k: gq[k].sum(0) for k in params}
            grads["features.weight"] = from_rows(grads["features.weight"], d)
            lr_grads = _first_order_step_size_grads(lrs, inner_grads, gq, heads_only, d) if step_size_grads else None
            return losses.sum(), grads, lr_grads
        if heads_only:
            hp = _shared_trunk_features(theta, effective(theta, B, eps, "batch", mom_for_query), xq, d)
        else:
            hp = _rows_features(pb, effective(pb, B, eps, "batch", mom_for_query), xq, d)
        losses, _ = task_losses(heads_forward(torch.relu(hp), pb), tasks.y_query, wq, weights)
        total = losses.sum()
        names = list(theta)
        leaves = [theta[k] for k in names] + ([a for sizes in lrs for a in sizes.values()] if step_size_grads else [])
        gs = torch.autograd.grad(total, leaves, allow_unused=True)
    grads, lr_grads = _split_grads(gs, leaves, names, lrs if step_size_grads else None)
    return total.detach(), grads, lr_grads


def _split_grads(gs, leaves: list[Tensor], names: list[str],
                 lrs: list[dict] | None) -> tuple[Params, list[dict] | None]:
    """autograd.grad's results over [theta..., step sizes...] as (grads by name, step-size grads
    mirroring lrs, or None); an unused leaf's gradient is zero."""
    gs = [torch.zeros_like(v) if g is None else g for v, g in zip(leaves, gs)]
    grads = dict(zip(names, gs[:len(names)]))
    if lrs is None:
        return grads, None
    flat = iter(gs[len(names):])
    return grads, [{k: next(flat) for k in sizes} for sizes in lrs]
