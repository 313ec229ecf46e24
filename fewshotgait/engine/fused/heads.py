"""The heads (mode, phase, incline) on the first layer's features, for training.

heads_forward keeps every intermediate, task_losses is the per-task weighted loss, and
heads_backward the hand-written, differentiable backward down to the features pre-activation
(second-order MAML differentiates it once more). Inference-only heads are predict.heads_predict.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from fewshotgait.model import Labels, LossWeights, Params


# ---------------------------------------------------------------------------------------------
# Heads: forward, loss, and a differentiable hand-written backward
# ---------------------------------------------------------------------------------------------


def _lin(a: Tensor, W: Tensor, b: Tensor) -> Tensor:
    if W.dim() == 2:
        return F.linear(a, W, b)
    return torch.baddbmm(b.unsqueeze(1), a, W.transpose(1, 2))


def _back(dout: Tensor, W: Tensor) -> Tensor:
    return dout @ W if W.dim() == 2 else torch.bmm(dout, W)


def heads_forward(h: Tensor, p: Params) -> dict:
    """Everything the heads compute from features h (B, N, H), kept for the backward."""
    f = {"h": h}
    f["m1p"] = _lin(h, p["mode.0.weight"], p["mode.0.bias"])
    f["m1"] = torch.relu(f["m1p"])
    f["ml"] = _lin(f["m1"], p["mode.2.weight"], p["mode.2.bias"])
    f["sm"] = torch.softmax(f["ml"], dim=-1)
    f["hm"] = torch.cat([h, f["sm"]], dim=-1)
    f["p1p"] = _lin(f["hm"], p["phase.0.weight"], p["phase.0.bias"])
    f["p1"] = torch.relu(f["p1p"])
    f["pl"] = _lin(f["p1"], p["phase.2.weight"], p["phase.2.bias"])
    f["i1p"] = _lin(f["hm"], p["incline.0.weight"], p["incline.0.bias"])
    f["i1"] = torch.relu(f["i1p"])
    f["inc"] = _lin(f["i1"], p["incline.2.weight"], p["incline.2.bias"]).squeeze(-1)
    return f


def task_losses(f: dict, y: Labels, w: Tensor, lw: LossWeights) -> tuple[Tensor, dict]:
    """Per-task loss (B,) = weighted CE(phase), RMSE(incline), CE(mode); w (B, N) sums to 1."""
    logp = torch.log_softmax(f["pl"], -1)
    logm = torch.log_softmax(f["ml"], -1)
    ce_phase = -(w * logp.gather(-1, y.phase.unsqueeze(-1)).squeeze(-1)).sum(1)
    ce_mode = -(w * logm.gather(-1, y.mode.unsqueeze(-1)).squeeze(-1)).sum(1)
    r = f["inc"] - y.incline
    rmse = torch.sqrt((w * r * r).sum(1))
    return lw.gait * ce_phase + lw.incline * rmse + lw.mode * ce_mode, {"logp": logp, "r": r, "rmse": rmse}


def heads_backward(f: dict, aux: dict, p: Params, y: Labels, w: Tensor, lw: LossWeights,
                   need_head_grads: bool = True) -> tuple[Tensor, dict]:
    """d(per-task loss)/d(features pre-activation) (B, N, H) and the heads' per-task gradients."""
    g = {}
    n_ph, n_mo = f["pl"].shape[-1], f["ml"].shape[-1]
    dpl = lw.gait * w[..., None] * (aux["logp"].exp() - F.one_hot(y.phase, n_ph).to(w.dtype))
    dml = lw.mode * w[..., None] * (f["sm"] - F.one_hot(y.mode, n_mo).to(w.dtype))
    dinc = (lw.incline * w * aux["r"] / aux["rmse"][:, None]).unsqueeze(-1)  # (B, N, 1)

    def layer(name, dout, a):
        if need_head_grads:
            g[f"{name}.weight"] = torch.bmm(dout.transpose(1, 2), a)
            g[f"{name}.bias"] = dout.sum(1)

    layer("phase.2", dpl, f["p1"])
    dp1p = _back(dpl, p["phase.2.weight"]) * (f["p1p"] > 0)
    layer("phase.0", dp1p, f["hm"])
    layer("incline.2", dinc, f["i1"])
    di1p = _back(dinc, p["incline.2.weight"]) * (f["i1p"] > 0)
    layer("incline.0", di1p, f["hm"])
    dhm = _back(dp1p, p["phase.0.weight"]) + _back(di1p, p["incline.0.weight"])
    H = f["h"].shape[-1]
    dh, dsm = dhm[..., :H], dhm[..., H:]
    sm = f["sm"]
    dml = dml + sm * (dsm - (sm * dsm).sum(-1, keepdim=True))
    layer("mode.2", dml, f["m1"])
    dm1p = _back(dml, p["mode.2.weight"]) * (f["m1p"] > 0)
    layer("mode.0", dm1p, f["h"])
    dh = dh + _back(dm1p, p["mode.0.weight"])
    return dh, g
