"""Metrics of one evaluated point, and the statistics that summarise many.

The held-out subject is the unit of inference: values are averaged within a subject (over its
tasks and repeats) first, then a Student-t 95% interval is taken across subjects.
"""
from __future__ import annotations

import math

import numpy as np
import torch
from scipy import stats

from .model import Labels, Outputs
from .schema import PHASES

METRICS = ("phase_accuracy", "mode_accuracy", "incline_rmse")
LOWER_IS_BETTER = {"incline_rmse"}
METRIC_TITLES = {"phase_accuracy": "Gait-phase accuracy", "mode_accuracy": "Locomotion-mode accuracy",
                 "incline_rmse": "Incline RMSE (deg)"}


def point_metrics(outputs: Outputs, y: Labels) -> dict:
    """Accuracies, incline RMSE and the raw gait-phase confusion counts (rows true, columns predicted)."""
    phase_pred = outputs.phase_logits.argmax(-1)
    mode_pred = outputs.mode_logits.argmax(-1)
    n_phase = len(PHASES)
    confusion = torch.bincount(y.phase * n_phase + phase_pred, minlength=n_phase * n_phase).reshape(n_phase, n_phase)
    rmse = float(torch.sqrt(torch.mean((outputs.incline.double() - y.incline.double()) ** 2)))
    return {
        "phase_accuracy": float((phase_pred == y.phase).double().mean()),
        "mode_accuracy": float((mode_pred == y.mode).double().mean()),
        "incline_rmse": rmse if math.isfinite(rmse) else float("nan"),
        "n": int(len(y.phase)),
        "confusion": confusion.tolist(),
    }


def t_interval(values, confidence: float = 0.95) -> dict:
    """Mean and Student-t interval; half-width 0 for a single value (no spread to estimate)."""
    values = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=np.float64)
    n = len(values)
    if n == 0:
        return {"mean": None, "half_width": None, "lo": None, "hi": None, "n": 0}
    mean = float(values.mean())
    if n == 1:
        half = 0.0
    else:
        half = float(stats.t.ppf(0.5 + confidence / 2, n - 1) * values.std(ddof=1) / math.sqrt(n))
    return {"mean": mean, "half_width": half, "lo": mean - half, "hi": mean + half, "n": n}


def wilcoxon_p(a, b) -> float | None:
    """Two-sided Wilcoxon signed-rank p over paired values; None when it cannot be computed."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if len(a) < 2 or len(a) != len(b):
        return None
    if np.allclose(a, b):
        return 1.0
    try:
        return float(stats.wilcoxon(a, b).pvalue)
    except ValueError:
        return None
