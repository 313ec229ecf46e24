"""Outputs of many parameter sets on the same windows: inference with the first layer folded.

first_layers folds every set's first layer (fixed BatchNorm statistics) into one (M, c) stack,
heads_predict runs the heads stacked, FoldedPredictors keeps both for several window sets and
fused_predict_many is one window set's outputs.
"""
from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

from fewshotgait.engine.fused.band import convT_dense
from fewshotgait.engine.fused.folding import effective
from fewshotgait.engine.fused.layout import FIRST_NAMES, HEAD_NAMES, Dims, normalize
from fewshotgait.model import Buffers, Outputs, Params


def first_layers(predictors: Sequence[tuple[Params, Buffers, object]], d: Dims) -> tuple[Tensor, Tensor]:
    """(M (S, H, C*k), c (S, H)) of parameter sets with fixed BatchNorm statistics."""
    stats = []
    for params, buffers, bn_stats in predictors:
        if isinstance(bn_stats, str):
            if bn_stats != "running":
                raise ValueError("the folded first layer needs fixed BatchNorm statistics")
            stats.append((buffers["bn_mean"], buffers["bn_var"]))
        else:
            stats.append(tuple(bn_stats))
    p = {k: torch.stack([params[k] for params, _, _ in predictors]) for k in FIRST_NAMES}
    mean, var = (torch.stack(v) for v in zip(*stats))
    eps = predictors[0][1]["bn_eps"]
    fl = effective(p, len(predictors), eps, (mean, var))
    W1 = p["features.weight"]
    M = convT_dense(W1, fl.E, d)
    c = p["features.bias"] + torch.bmm(W1.view(len(predictors), d.H, d.F, d.L).sum(-1), fl.q.unsqueeze(-1)).squeeze(-1)
    return M, c


def heads_predict(h: Tensor, p: Params) -> Outputs:
    """Head outputs for stacked parameter sets (S leading) from features h (S, N, H), inference only:
    the phase and incline first layers run as one GEMM, the mode softmax joins it without a concat."""
    H = h.shape[-1]
    hidden = p["phase.0.weight"].shape[1]
    m1 = torch.relu(torch.baddbmm(p["mode.0.bias"].unsqueeze(1), h, p["mode.0.weight"].transpose(1, 2)))
    ml = torch.baddbmm(p["mode.2.bias"].unsqueeze(1), m1, p["mode.2.weight"].transpose(1, 2))
    sm = torch.softmax(ml, dim=-1)
    W = torch.cat([p["phase.0.weight"], p["incline.0.weight"]], dim=1)  # (S, 2*hidden, H + modes)
    b = torch.cat([p["phase.0.bias"], p["incline.0.bias"]], dim=1)
    z = torch.baddbmm(b.unsqueeze(1), h, W[:, :, :H].transpose(1, 2))
    z = torch.baddbmm(z, sm, W[:, :, H:].transpose(1, 2)).relu_()
    pl = torch.baddbmm(p["phase.2.bias"].unsqueeze(1), z[..., :hidden], p["phase.2.weight"].transpose(1, 2))
    inc = torch.baddbmm(p["incline.2.bias"].unsqueeze(1), z[..., hidden:], p["incline.2.weight"].transpose(1, 2))
    return Outputs(ml, pl, inc.squeeze(-1))


class FoldedPredictors:
    """Several (params, buffers, bn_stats) folded once, to predict on several window sets.

    The folded first layers (first_layers) and the stacked heads are built at construction: scoring
    every step count of one adaptation on its calibration set and then on each evaluation trial
    builds them once instead of once per window set (they were an eighth of a cell's time).
    """

    @torch.no_grad()
    def __init__(self, predictors: Sequence[tuple[Params, Buffers, object]]):
        self.count = len(predictors)
        if not predictors:
            return
        self.Ms, self.cs = first_layers(predictors, Dims(predictors[0][0]))
        self.heads = {k: torch.stack([p[k] for p, _, _ in predictors]) for k in HEAD_NAMES}
        self.groups: dict = {}  # predictors sharing an input scaling share the normalised windows
        for i, (_, b, _) in enumerate(predictors):
            self.groups.setdefault((id(b["input_mean"]), id(b["input_std"])), (b, []))[1].append(i)

    @torch.no_grad()
    def __call__(self, x: Tensor, chunk: int = 8192) -> list[Outputs]:
        """Each parameter set's outputs on the windows x (N, C, k), chunk windows at a time."""
        parts: list[list[Outputs]] = [[] for _ in range(self.count)]
        if not self.count:
            return []
        for start in range(0, len(x), chunk):
            xc = x[start:start + chunk]
            for b, idx in self.groups.values():
                xt = normalize(xc, b)
                h = torch.baddbmm(self.cs[idx].unsqueeze(1), xt.expand(len(idx), *xt.shape),
                                  self.Ms[idx].transpose(1, 2)).relu_()
                out = heads_predict(h, {k: v[idx] for k, v in self.heads.items()})
                for j, i in enumerate(idx):
                    parts[i].append(Outputs(out.mode_logits[j], out.phase_logits[j], out.incline[j]))
        return [r[0] if len(r) == 1 else Outputs(*(torch.cat(part) for part in zip(*r))) for r in parts]


def fused_predict_many(predictors: Sequence[tuple[Params, Buffers, object]], x: Tensor,
                       chunk: int = 8192) -> list[Outputs]:
    """Outputs of several (params, buffers, bn_stats) on the same windows x (N, C, k).

    Windows are normalised once per input scaling; the first layers of all parameter sets are one
    GEMM; the heads run stacked (one bmm per layer for all sets). FoldedPredictors keeps the folded
    operators for more window sets.
    """
    return FoldedPredictors(predictors)(x, chunk)
