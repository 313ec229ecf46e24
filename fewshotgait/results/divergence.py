"""When a fine-tune counts as diverged: the rule of docs/STATISTICS.md ("Diverged points").

A point at s > 0 steps is `diverged` when fine-tuning took it past a bound that the model at 0 steps
(the same calibration set, no step taken) was within:

- "non_finite": a non-finite prediction on the evaluation windows;
- "incline_rmse": an incline RMSE on the evaluation windows above run.diverged_rmse_deg (90 deg)
  while the model at 0 steps was at or below it;
- "calibration_loss": the loss on the calibration set (the fine-tuning loss: model.loss with the
  suite's weights and the predictor's BatchNorm statistics, the mean over the set) above
  run.diverged_loss_ratio (10) times that loss at 0 steps, or non-finite where that one is finite.

The loss is compared as a mean: `finetune.step = "sum"` scales both sides by n, so the ratio is the
same. A point at 0 steps is never diverged (nothing was fine-tuned): non-finite predictions there
are the method's failure, and a finite but poor one is its result.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from fewshotgait.results.metrics import incline_rmse
from fewshotgait.model import Labels, LossWeights, Outputs, outputs_loss

RULES = ("non_finite", "incline_rmse", "calibration_loss")


@dataclass(frozen=True)
class Bounds:
    rmse_deg: float = math.inf  # inf: no bound (a run folder from before the bounds)
    loss_ratio: float = math.inf

    @classmethod
    def of(cls, run) -> Bounds:
        """The bounds of a [run] section (config.sections.RunSettings)."""
        return cls(float(run.diverged_rmse_deg), float(run.diverged_loss_ratio))

    @property
    def needs_loss(self) -> bool:
        return math.isfinite(self.loss_ratio)


def finite(outputs: Outputs) -> bool:
    return all(bool(torch.isfinite(t).all()) for t in outputs)


def calibration_loss(outputs: Outputs, y: Labels, weights: LossWeights) -> float:
    """The fine-tuning loss of outputs on the calibration set, in float64 (so a huge loss stays finite)."""
    return float(outputs_loss(Outputs(*(t.double() for t in outputs)), y, weights))


def divergence(outputs: Outputs, y: Labels, baseline_rmse: float, bounds: Bounds,
               loss: float | None = None, baseline_loss: float | None = None) -> dict | None:
    """None for a point within the bounds; else the record's "divergence" block: the rule that fired
    first (in RULES order), the incline RMSE and the calibration-loss ratio to 0 steps (None where not
    measured or not finite)."""
    measured = loss is not None and baseline_loss is not None and math.isfinite(baseline_loss)
    ratio = None
    if measured and baseline_loss > 0:
        ratio = loss / baseline_loss if math.isfinite(loss) else math.inf
    if not finite(outputs):
        rule = "non_finite"
        rmse = None
    else:
        rmse = incline_rmse(outputs, y)
        if rmse > bounds.rmse_deg and not baseline_rmse > bounds.rmse_deg:
            rule = "incline_rmse"
        elif measured and not loss <= bounds.loss_ratio * baseline_loss:
            rule = "calibration_loss"
        else:
            return None
    return {"rule": rule, "incline_rmse": rmse if rmse is not None and math.isfinite(rmse) else None,
            "calibration_loss_ratio": ratio if ratio is not None and math.isfinite(ratio) else None}
