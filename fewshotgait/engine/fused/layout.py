"""The parameter names, shapes and small helpers every part of the fused path shares.

The DCNN's parameter names (what `supports` recognises), Dims (the model's sizes from its
parameters), the fine-tuning step-size lists, window normalisation and weights, the conv's valid
taps, and the "rows" layout of per-task features weights that the N-step meta-gradient works in.
Everything else in the package builds on these; they import nothing of it.
"""
from __future__ import annotations

import torch
from torch import Tensor

from fewshotgait.model import Buffers, Params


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
# The rows layout of per-task features weights
# ---------------------------------------------------------------------------------------------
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
