"""The per-task convolution products: the banded operator, corr and convT.

band_operator / apply_band: y -> convT(corr(y, E_a), E_b) as a blocked banded (C*k x C*k) map, how
the one-step meta-gradient reaches the adapted features weight without forming it. corr_dense /
convT_dense: the features-weight gradient and M for per-task weights (fine-tuning, prediction);
corr_rows / convT_rows / features_grad_rows: the same in the rows layout (the N-step path).
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import torch
import torch.nn.functional as F
from torch import Tensor

from fewshotgait.engine.fused.layout import Dims

if TYPE_CHECKING:
    from fewshotgait.engine.fused.folding import FirstLayer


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
