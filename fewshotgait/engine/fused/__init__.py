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

The package, by role (each module's docstring says more; this package re-exports what callers use,
so `from fewshotgait.engine import fused; fused.X` reads as before):

- layout: parameter names, `supports`, Dims, window normalisation, the rows layout.
- folding: BatchNorm statistics from patch moments, E and q (`effective`), M = convT(W1, E).
- band: the banded operator and the per-task corr / convT products.
- heads: the heads' forward, per-task losses and hand-written backward.
- gradients: per-task losses and gradients at shared or per-task params; `loss_and_grad`.
- meta: `fused_meta_loss_and_grad` and the N-step `fused_meta_loss_and_grad_steps`.
- finetune: `fused_finetune_many`.
- predict: `fused_predict_many`, `FoldedPredictors`.
"""
from __future__ import annotations

from fewshotgait.engine.fused.band import BAND_BLOCK, apply_band, band_operator
from fewshotgait.engine.fused.finetune import fused_finetune_many
from fewshotgait.engine.fused.folding import batch_stats, effective, patch_moments
from fewshotgait.engine.fused.gradients import loss_and_grad
from fewshotgait.engine.fused.layout import (HEAD_NAMES, Dims, normalize, step_size_list, step_sizes_at, supports,
                                             uniform_weights)
from fewshotgait.engine.fused.meta import STEP_CHUNK, fused_meta_loss_and_grad, fused_meta_loss_and_grad_steps
from fewshotgait.engine.fused.predict import FoldedPredictors, fused_predict_many

# What code outside the package uses (fewshotgait/, methods/, tests/, the docs' fused.X); the rest
# is imported from its module.
__all__ = [
    "BAND_BLOCK", "HEAD_NAMES", "STEP_CHUNK", "Dims", "FoldedPredictors", "apply_band", "band_operator", "batch_stats",
    "effective", "fused_finetune_many", "fused_meta_loss_and_grad", "fused_meta_loss_and_grad_steps",
    "fused_predict_many", "loss_and_grad", "normalize", "patch_moments", "step_size_list", "step_sizes_at",
    "supports", "uniform_weights",
]
