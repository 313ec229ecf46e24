"""The DCNN with conv -> BatchNorm -> Linear folded into one affine map: the fast, exact path.

There is no nonlinearity between the convolution, the BatchNorm and the features Linear, so for
given BatchNorm statistics (running, a calibration set's, or a batch's own) they are one affine
map of the normalised window x~ (C*k values):

    s = gamma / sqrt(var + eps)                       (F,)      BN scale per filter
    E = s * Wc                                        (F, C, K) BN-scaled conv weight
    q = beta + s * (bc - mean)                        (F,)      what BN adds per filter
    M[j, c, tau] = sum_{f,t} W1[j, f, tau - t] E[f, c, t]      (H, C*k)  = convT(W1, E)
    c = b1 + sum_l W1[:, :, l] q                      (H,)
    h = relu(x~ M^T + c)

A window costs 2*C*k*H multiply-adds in the first layer instead of 2*(C*K*F*L + F*L*H): 6x fewer
FLOPs for the default model. Batch statistics are closed forms of the input patches' moments
(a patch = the C*K values one conv output sees): mean = Wc.pbar + bc, var_f = Wc_f Sigma Wc_f^T,
so conv.bias cancels exactly, as it does in BatchNorm.

What is built on it (all equal to the plain model.forward / autograd computation to float
precision; tests/test_fused.py and tests/test_engine.py check it):

- `shared_forward_and_grads`: the loss and its gradient per task for a batch of tasks at shared
  parameters, with a hand-written backward that stays differentiable (so autograd can
  differentiate it once more for second-order MAML); `_per_task_forward_and_grads` the same at
  per-task parameters (calibration sets, padded and weighted).
- `fused_meta_loss_and_grad`: MAML / FOMAML meta-gradient of a meta-batch, all tasks at once, no vmap.
  The adapted features weight W1' = W1 - a*G_i is never formed: G_i = corr(dM_i, E_i) + dc_i q_i
  enters the query's M'_i through a (C*k x C*k) banded operator K(E_i, E''_i), so the per-task
  work stays in the C*k = 400 dimensional input space and the big GEMMs are shared by all tasks.
- `fused_meta_loss_and_grad_steps`: N inner steps with step sizes per step and per parameter (and
  their gradients) and any adapted subset: step 1 at the shared theta, the later steps per task with
  the features weight in a "rows" layout (one bmm per task per convolution product); heads only
  (ANIL) computes the trunk's features once per task. Second order by autograd through the
  hand-written inner gradients; first order hand-written throughout.
- `loss_and_grad`: model.loss of one batch and its gradient (a supervised training step).
- `fused_finetune_many`: SGD fine-tuning of many calibration sets at once, by any of
  method.FineTuning's step rules (a full-batch step on the mean or the summed loss, or an epoch of
  mini-batches), optionally with per-parameter step sizes.
- `fused_predict_many`: outputs of several parameter sets (e.g. every fine-tuning step) on the same
  windows, one GEMM for all their first layers; `FoldedPredictors` keeps those folded layers for
  several window sets.
"""
from __future__ import annotations

from collections.abc import Collection, Sequence
from contextlib import contextmanager

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from fewshotgait.engine.precision import full
from fewshotgait.model import FEATURE_EXTRACTOR_FROZEN, Buffers, Labels, LossWeights, Outputs, Params

HEAD_LAYERS = ("mode.0", "mode.2", "phase.0", "phase.2", "incline.0", "incline.2")
HEAD_NAMES = tuple(f"{layer}.{kind}" for layer in HEAD_LAYERS for kind in ("weight", "bias"))
FIRST_NAMES = ("conv.weight", "conv.bias", "bn.weight", "bn.bias", "features.weight", "features.bias")
PARAM_NAMES = FIRST_NAMES + HEAD_NAMES


def step_size_list(step_sizes) -> list[dict]:
    """A fine-tuning step_sizes argument (one dict for every step, or a list of them) as a list."""
    return [step_sizes] if isinstance(step_sizes, dict) else list(step_sizes)


def step_sizes_at(step_sizes, j: int) -> dict:
    """The step sizes of fine-tuning step j: the dict itself, or entry j of a list (its last entry
    repeating past its end)."""
    if isinstance(step_sizes, dict):
        return step_sizes
    if len(step_sizes) == 0:
        raise ValueError("step_sizes needs at least one entry")
    return step_sizes[min(j, len(step_sizes) - 1)]


def supports(params: Params) -> bool:
    """True when params are the DCNN of model.py (the only model this path knows)."""
    return set(params) == set(PARAM_NAMES) and params["conv.weight"].dim() == 3


# ---------------------------------------------------------------------------------------------
# Shapes and small helpers
# ---------------------------------------------------------------------------------------------


class Dims:
    """C channels, k window, F filters, K kernel, L = k - K + 1 conv length, H feature dim."""

    def __init__(self, params: Params):
        self.F, self.C, self.K = params["conv.weight"].shape[-3:]
        self.H = params["features.bias"].shape[-1]
        self.L = params["features.weight"].shape[-1] // self.F
        self.k = self.L + self.K - 1
        self.D = self.C * self.k  # input dimension of the folded first layer


def normalize(x: Tensor, buffers: Buffers) -> Tensor:
    """(..., C, k) windows -> (..., C*k) normalised by the input scaling buffers."""
    xt = (x - buffers["input_mean"][:, None]) / buffers["input_std"][:, None]
    return xt.reshape(*x.shape[:-2], -1)


def uniform_weights(B: int, N: int, like: Tensor) -> Tensor:
    return torch.full((B, N), 1.0 / N, dtype=like.dtype, device=like.device)


def _valid_taps(k: int, K: int, like: Tensor) -> Tensor:
    """J[t, tau] = 1 when output position tau - t is inside the conv output [0, L)."""
    L = k - K + 1
    t = torch.arange(K, device=like.device)[:, None]
    tau = torch.arange(k, device=like.device)[None, :]
    return ((tau - t >= 0) & (tau - t < L)).to(dtype=like.dtype, device=like.device)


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


BAND_BLOCK = 20  # output positions per block of the band operator


def _block_geometry(k: int, K: int) -> tuple[int, int, int]:
    """(T, nb, W): block length, number of blocks, input positions one block reads."""
    T = min(BAND_BLOCK, k)
    return T, -(-k // T), T + 2 * (K - 1)


_SHIFTS: dict = {}


def _block_shifts(k: int, K: int, like: Tensor) -> Tensor:
    """S (K*K, nb*W*T): S[(t,t'),(q,w,s)] = 1 when the input position q*T + w - (K-1) equals l + t and
    the output position q*T + s equals l + t' for an l in [0, L) (and the output exists)."""
    key = (k, K, like.dtype, like.device)
    if key not in _SHIFTS:
        L = k - K + 1
        T, nb, W = _block_geometry(k, K)
        S = torch.zeros(K, K, nb, W, T, dtype=like.dtype)
        for t in range(K):
            for t2 in range(K):
                for l in range(L):
                    tau, tau2 = l + t, l + t2
                    q, s_ = divmod(tau2, T)
                    S[t, t2, q, tau - q * T + K - 1, s_] = 1
        _SHIFTS[key] = S.reshape(K * K, nb * W * T).to(like.device)
    return _SHIFTS[key]


def band_operator(E_a: Tensor, E_b: Tensor, d: Dims) -> Tensor:
    """The linear map y -> convT(corr(y, E_a), E_b) on (C*k)-vectors (exactly, with the conv's
    boundaries), as blocks Kop (B, nb, C*W, C*T): output positions [q*T, q*T + T) of every channel
    read input positions [q*T - (K-1), q*T + T + K - 1) of every channel (the map is banded: an
    output depends on inputs at most K-1 positions away). Entry values: sum over l in [0, L) of
    P[c, tau - l, c', tau' - l], P[c,t,c',t'] = sum_f E_a[f,c,t] E_b[f,c',t']."""
    B, C, k, K = E_a.shape[0], d.C, d.k, d.K
    T, nb, W = _block_geometry(k, K)
    P = torch.bmm(E_a.reshape(B, d.F, -1).transpose(1, 2), E_b.reshape(B, d.F, -1))  # [(c,t),(c',t')]
    P = P.view(B, C, K, C, K).permute(0, 3, 1, 2, 4).reshape(B * C * C, K * K)  # [(b,c',c),(t,t')]
    blocks = (P @ _block_shifts(k, K, P)).view(B, C, C, nb, W, T)  # [b, c', c, q, w, s]
    return blocks.permute(0, 3, 2, 4, 1, 5).reshape(B, nb, C * W, C * T)


class _ApplyBand(torch.autograd.Function):
    """out = rows of Y through the blocked band operator; one bmm per direction, explicit fold."""

    @staticmethod
    def forward(ctx, Y, Kop, C, k, K):
        B, H = Y.shape[:2]
        T, nb, W = _block_geometry(k, K)
        Yp = F.pad(Y.view(B, H, C, k), (K - 1, nb * T - k + K - 1))
        Yb = Yp.unfold(-1, W, T).permute(0, 3, 1, 2, 4).reshape(B * nb, H, C * W)  # input window of block q
        out = torch.bmm(Yb, Kop.reshape(B * nb, C * W, C * T)).view(B, nb, H, C, T)
        ctx.save_for_backward(Yb, Kop)
        ctx.dims = (B, H, C, k, K)
        return out.permute(0, 2, 3, 1, 4).reshape(B, H, C, nb * T)[..., :k].reshape(B, H, C * k)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad):
        Yb, Kop = ctx.saved_tensors
        B, H, C, k, K = ctx.dims
        T, nb, W = _block_geometry(k, K)
        g = F.pad(grad.reshape(B, H, C, k), (0, nb * T - k)).view(B, H, C, nb, T)
        g = g.permute(0, 3, 1, 2, 4).reshape(B * nb, H, C * T)
        dY = dK = None
        if ctx.needs_input_grad[1]:
            dK = torch.bmm(Yb.transpose(1, 2), g).view_as(Kop)
        if ctx.needs_input_grad[0]:
            dYb = torch.bmm(g, Kop.reshape(B * nb, C * W, C * T).transpose(1, 2)).view(B, nb, H, C, W)
            dYp = grad.new_zeros(B, H, C, nb * T + 2 * (K - 1))
            for q in range(nb):
                dYp[..., q * T:q * T + W] += dYb[:, q]
            dY = dYp[..., K - 1:K - 1 + k].reshape(B, H, C * k)
        return dY, dK, None, None, None


def apply_band(Y: Tensor, Kop: Tensor, d: Dims) -> Tensor:
    """Rows of Y (B, H, C*k) through band_operator's map: (B, H, C*k)."""
    return _ApplyBand.apply(Y, Kop, d.C, d.k, d.K)


def corr_dense(dM: Tensor, E: Tensor, d: Dims) -> Tensor:
    """corr(dM_b, E_b) (B, H, F*L): the features-weight gradient for each task (dense)."""
    B = dM.shape[0]
    u = dM.view(B, d.H, d.C, d.k).unfold(-1, d.L, 1).reshape(B, d.H, d.C * d.K, d.L)  # dM[j, c, l + t]
    return torch.matmul(E.reshape(B, 1, d.F, d.C * d.K), u).reshape(B, d.H, d.F * d.L)


def convT_dense(W1: Tensor, E: Tensor, d: Dims) -> Tensor:
    """M (B, H, C*k) = convT(W1_b, E_b) for per-task weights W1 (B, H, F*L)."""
    B = W1.shape[0]
    Et = E.reshape(B, d.F, d.C * d.K).transpose(1, 2).unsqueeze(1)  # (B, 1, C*K, F)
    r = torch.matmul(Et, W1.view(B, d.H, d.F, d.L)).view(B, d.H, d.C, d.K, d.L)  # [j, c, t, l]
    out = r.new_zeros(B, d.H, d.C, d.k)
    for t in range(d.K):  # M[j, c, l + t] += r[j, c, t, l]
        out[..., t:t + d.L] += r[:, :, :, t]
    return out.reshape(B, d.H, d.D)


def _window_patches(dM: Tensor, d: Dims) -> Tensor:
    """(B, C*K, H*L) with [b, (c,t), (j,l)] = dM[b, j, c, l + t]."""
    B = dM.shape[0]
    return dM.view(B, d.H, d.C, d.k).unfold(-1, d.L, 1).permute(0, 2, 3, 1, 4).reshape(B, d.C * d.K, d.H * d.L)


# The N-step meta-gradient keeps per-task features weights in a "rows" layout R (B, F, H*L),
# R[b, f, (j, l)] = W1_b[j, f*L + l], in which each per-task convolution product is one well-shaped
# bmm (corr_dense and convT_dense broadcast into B*H tiny products and move W1 between layouts; they
# stay as they are for the paths they serve, which keep their results bit for bit).


def to_rows(W: Tensor, d: Dims) -> Tensor:
    """A features-weight-shaped tensor (..., H, F*L) in the rows layout (..., F, H*L)."""
    lead = W.shape[:-2]
    return W.reshape(*lead, d.H, d.F, d.L).transpose(-3, -2).reshape(*lead, d.F, d.H * d.L)


def from_rows(R: Tensor, d: Dims) -> Tensor:
    """to_rows' inverse."""
    lead = R.shape[:-2]
    return R.reshape(*lead, d.F, d.H, d.L).transpose(-3, -2).reshape(*lead, d.H, d.F * d.L)


def rows_sum(R: Tensor, d: Dims) -> Tensor:
    """sum over l of W1[b, j, f, l] as (B, H, F) (a transposed view) from rows R (B, F, H*L)."""
    return R.view(R.shape[0], d.F, d.H, d.L).sum(-1).transpose(1, 2)


def corr_rows(dM: Tensor, E: Tensor, d: Dims, patches: Tensor | None = None) -> Tensor:
    """corr_dense(dM, E, d) in the rows layout (B, F, H*L): one bmm per task."""
    patches = _window_patches(dM, d) if patches is None else patches
    return torch.bmm(E.reshape(E.shape[0], d.F, d.C * d.K), patches)


def convT_rows(R: Tensor, E: Tensor, d: Dims) -> Tensor:
    """convT_dense(W1, E, d) from rows R (B, F, H*L): one bmm per task and K shifted adds, (B, H, C*k)."""
    B = R.shape[0]
    r = torch.bmm(E.reshape(B, d.F, d.C * d.K).transpose(1, 2), R).view(B, d.C, d.K, d.H, d.L)
    out = r.new_zeros(B, d.H, d.C, d.k)
    for t in range(d.K):  # M[j, c, l + t] += r[c, t, j, l]
        out[..., t:t + d.L] += r[:, :, t].transpose(1, 2)
    return out.reshape(B, d.H, d.D)


def features_grad_rows(dM: Tensor, dc: Tensor, fl: "FirstLayer", d: Dims, patches: Tensor | None = None) -> Tensor:
    """The features-weight gradient per task, rows layout: corr(dM_b, E_b) + dc_b q_b^T at every l."""
    B = dM.shape[0]
    G = corr_rows(dM, fl.E, d, patches).view(B, d.F, d.H, d.L) + (fl.q[:, :, None] * dc[:, None, :]).unsqueeze(-1)
    return G.view(B, d.F, d.H * d.L)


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


# ---------------------------------------------------------------------------------------------
# Forward, loss and per-task gradients for a batch of tasks sharing parameters
# ---------------------------------------------------------------------------------------------


def prepare(x: Tensor, buffers: Buffers, d: Dims, w: Tensor | None, batch_stats_needed: bool):
    """Normalised windows, weights and (if needed) patch moments of a (B, N, C, k) batch."""
    B, N = x.shape[:2]
    xt = normalize(x, buffers)
    if w is None:
        w = uniform_weights(B, N, xt)
    moments = patch_moments(xt, w, d) if batch_stats_needed else None
    return xt, w, moments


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


# ---------------------------------------------------------------------------------------------
# Fine-tuning many calibration sets at once, and evaluating many predictors at once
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
