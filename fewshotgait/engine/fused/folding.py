"""The first layer folded: conv -> BatchNorm -> Linear as one affine map (M, c) per task.

BatchNorm statistics from the input patches' moments (patch_moments, batch_stats, prepare), the
BN-scaled conv weight E and offset q (effective, FirstLayer), M = convT(W1, E) for a shared
features weight (unfold_w1, fold_M, and its gradient unfold_M_grad), and the conv and BatchNorm
parameter gradients from dE, dq (first_layer_param_grads).
"""
from __future__ import annotations

from contextlib import contextmanager

import torch
import torch.nn.functional as F
from torch import Tensor

from fewshotgait.engine.fused.layout import Dims, normalize, uniform_weights
from fewshotgait.engine.precision import full
from fewshotgait.model import Buffers, Params


# ---------------------------------------------------------------------------------------------
# BatchNorm statistics from input moments
# ---------------------------------------------------------------------------------------------


@contextmanager
def float32_statistics():
    """BatchNorm statistics stay float32 under bf16 autocast (run.precision = "bf16"): a variance
    made of bf16 products (Gram minus squared mean) can come out negative, and sqrt(var + eps)
    NaN. Autocast is per device type: both are off (run.device)."""
    with torch.autocast("cpu", enabled=False), torch.autocast("cuda", enabled=False):
        yield


@float32_statistics()
def patch_moments(xt: Tensor, w: Tensor, d: Dims) -> tuple[Tensor, Tensor]:
    """Weighted mean (B, C*K) and covariance (B, C*K, C*K) of the conv input patches.

    xt (B, N, C*k) normalised windows, w (B, N) window weights summing to 1 per task; every window
    contributes its L patches equally, as BatchNorm's mean over (N, L) does. Computed from the
    window Gram (a well-shaped GEMM) after a per-task shift (covariance is shift invariant; the
    shift keeps the second moment free of cancellation).
    """
    B, N, _ = xt.shape
    xt, w = full(xt), full(w)
    shift = (w[:, :, None] * xt).sum(1).view(B, d.C, d.k).mean(-1)  # per-task channel mean
    xs = (xt.view(B, N, d.C, d.k) - shift[:, None, :, None]).reshape(B, N, d.D)
    mean_window = (w[:, :, None] * xs).sum(1).view(B, d.C, d.k)  # (B, C, k)
    pbar = mean_window.unfold(-1, d.L, 1).mean(-1).reshape(B, d.C * d.K)  # (B, C*K)
    gram = torch.bmm((xs * w[:, :, None]).transpose(1, 2), xs)  # (B, D, D)
    # second[(c,t1),(c',t2)] = mean over l of gram[(c,l+t1),(c',l+t2)]
    idx = _moment_index(d.C, d.k, d.K, xt.device)
    second = gram.view(B, -1).index_select(1, idx).view(B, d.C * d.K * d.C * d.K, d.L).mean(-1)
    second = second.view(B, d.C * d.K, d.C * d.K)
    sigma = second - pbar[:, :, None] * pbar[:, None, :]
    return pbar + shift.repeat_interleave(d.K, dim=1), sigma


@float32_statistics()
def batch_stats(wc: Tensor, bc: Tensor, pbar: Tensor, sigma: Tensor) -> tuple[Tensor, Tensor]:
    """BatchNorm input mean and biased variance per filter, (B, F) each, from patch moments."""
    wf = wc.reshape(*wc.shape[:-2], -1)  # (B?, F, C*K)
    mean = (wf * pbar[:, None, :]).sum(-1) + bc
    var = (torch.matmul(wf, sigma) * wf).sum(-1)
    return mean, var


# ---------------------------------------------------------------------------------------------
# The folded first layer
# ---------------------------------------------------------------------------------------------


class FirstLayer:
    """Per task b: E (B, F, C, K), q (B, F), and what they were made from (for the backward)."""

    def __init__(self, E, q, s, var, eps, scale_src, mean_term, batch):
        self.E, self.q, self.s, self.var, self.eps = E, q, s, var, eps
        self.scale_src = scale_src  # conv weight (B?, F, C, K) that E scales
        self.mean_term = mean_term  # (B, F): bc - mean (fixed stats) or -(Wc.pbar) (batch)
        self.batch = batch


def effective(p: Params, B: int, eps: Tensor, stats, moments=None) -> FirstLayer:
    """E and q per task. stats: "batch" (needs moments = (pbar, sigma)) or (mean, var) tensors of
    shape (F,) or (B, F)."""
    wc, bc, gamma, beta = p["conv.weight"], p["conv.bias"], p["bn.weight"], p["bn.bias"]
    if isinstance(stats, str):
        if stats != "batch":
            raise ValueError(f"stats must be 'batch' or (mean, var), got {stats!r}")
        pbar, sigma = moments
        with float32_statistics():
            wf = full(wc.reshape(*wc.shape[:-2], -1))
            var = (torch.matmul(wf, sigma) * wf).sum(-1)  # (B, F)
            mean_term = -(wf * pbar[:, None, :]).sum(-1)  # bc - mean, with bc cancelled exactly
        batch = True
    else:
        mean, var = stats
        mean_term = (bc - mean).expand(B, -1) if (bc - mean).dim() == 1 else bc - mean
        var = var.expand(B, -1) if var.dim() == 1 else var
        batch = False
    s = gamma / torch.sqrt(var + eps)  # (B, F)
    E = s[:, :, None, None] * wc  # (B, F, C, K)
    q = beta + s * mean_term
    return FirstLayer(E, q, s, var, eps, wc, mean_term, batch)


def unfold_w1(W1: Tensor, d: Dims) -> Tensor:
    """Ut (F*K, H*k) with Ut[(f,r),(j,tau)] = W1[j, f, tau + r - K + 1] (zero outside [0, L))."""
    W1 = W1.reshape(d.H, d.F, d.L)
    return F.pad(W1, (d.K - 1, d.K - 1)).unfold(2, d.K, 1).permute(1, 3, 0, 2).reshape(d.F * d.K, d.H * d.k)


def fold_M(Ut: Tensor, E: Tensor, d: Dims) -> Tensor:
    """M (B, H, C*k) = convT(W1, E_b) for every task b at once (shared W1, one GEMM)."""
    B = E.shape[0]
    e = E.flip(-1).transpose(1, 2).reshape(B * d.C, d.F * d.K)  # [(b,c),(f,r)]
    m = e @ Ut  # (B*C, H*k)
    return m.view(B, d.C, d.H, d.k).transpose(1, 2).reshape(B, d.H, d.D)


def unfold_M_grad(Ut: Tensor, dM: Tensor, d: Dims) -> Tensor:
    """dE (B, F, C, K) from dM (B, H, C*k) through M = fold_M(Ut, E) (shared W1)."""
    B = dM.shape[0]
    dm = dM.view(B, d.H, d.C, d.k).transpose(1, 2).reshape(B * d.C, d.H * d.k)
    de = dm @ Ut.transpose(0, 1)  # (B*C, F*K)
    return de.view(B, d.C, d.F, d.K).transpose(1, 2).flip(-1)


_MOMENT_INDEX: dict = {}


def _moment_index(C: int, k: int, K: int, device) -> Tensor:
    """Flat Gram positions ((c,l+t),(c',l+t')) ordered by ((c,t),(c',t'), l): L per patch pair."""
    key = (C, k, K, str(device))
    if key not in _MOMENT_INDEX:
        L = k - K + 1
        c1, t1, c2, t2, l = torch.meshgrid(*(torch.arange(n) for n in (C, K, C, K, L)), indexing="ij")
        _MOMENT_INDEX[key] = ((c1 * k + l + t1) * (C * k) + (c2 * k + l + t2)).reshape(-1).to(device)
    return _MOMENT_INDEX[key]


def first_layer_param_grads(fl: FirstLayer, dE: Tensor, dq: Tensor, moments=None) -> dict:
    """conv and BN parameter gradients (B, ...) from dE (B, F, C, K) and dq (B, F)."""
    wc = fl.scale_src
    s, var = fl.s, fl.var
    ds = (dE * wc).sum((-1, -2)) + dq * fl.mean_term
    g = {"bn.bias": dq, "bn.weight": ds / torch.sqrt(var + fl.eps)}
    dwc = s[:, :, None, None] * dE
    if fl.batch:  # var and the mean depend on the conv weight; the conv bias cancels
        pbar, sigma = moments
        B = dq.shape[0]
        wf = wc.reshape(*wc.shape[:-2], -1)
        dvar = -0.5 * ds * s / (var + fl.eps)
        extra = -(s * dq)[:, :, None] * pbar[:, None, :] + 2 * dvar[:, :, None] * torch.matmul(wf, sigma)
        g["conv.weight"] = dwc + extra.view(B, *wc.shape[-3:])
        g["conv.bias"] = torch.zeros_like(dq)
    else:  # given statistics are constants
        g["conv.weight"] = dwc
        g["conv.bias"] = s * dq
    return g


def prepare(x: Tensor, buffers: Buffers, d: Dims, w: Tensor | None, batch_stats_needed: bool):
    """Normalised windows, weights and (if needed) patch moments of a (B, N, C, k) batch."""
    B, N = x.shape[:2]
    xt = normalize(x, buffers)
    if w is None:
        w = uniform_weights(B, N, xt)
    moments = patch_moments(xt, w, d) if batch_stats_needed else None
    return xt, w, moments
