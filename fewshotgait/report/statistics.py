"""The statistics across subjects: intervals, the Wilcoxon signed-rank test and Holm's adjustment.

The held-out subject is the unit of inference: values are aggregated within a subject (over its
tasks and repeats) first, then an interval is taken across subjects (report.interval): a
percentile bootstrap over subjects (the default; it never leaves the range of the values, so an
accuracy interval stays in [0, 1]) or a Student-t interval (symmetric; it can leave [0, 1]).
"""
from __future__ import annotations

import math

import numpy as np
from scipy import stats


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


INTERVALS = ("bootstrap", "t")
INTERVAL_TEXT = {"bootstrap": "95% percentile bootstrap", "t": "95% Student-t interval"}
BOOTSTRAP_RESAMPLES = 10000
BOOTSTRAP_SEED = 0  # a fixed stream: the same values always give the same interval


def resampled_statistic(values: np.ndarray, weights: np.ndarray, rms: bool, idx: np.ndarray) -> np.ndarray:
    """The weighted mean (rms: root of the weighted mean square) of values[idx] along the last axis."""
    moment = values ** 2 if rms else values
    out = (weights[idx] * moment[idx]).sum(-1) / weights[idx].sum(-1)
    return np.sqrt(out) if rms else out


def bootstrap_interval(values, weights=None, rms: bool = False, confidence: float = 0.95,
                       resamples: int = BOOTSTRAP_RESAMPLES) -> dict:
    """Point estimate and percentile-bootstrap interval, resampling the values with replacement.

    The statistic is the mean, or with `weights` the weighted mean (a pooled accuracy: weights are
    window counts), or with `rms` the root of the weighted mean square (a pooled RMSE). Every
    resampled statistic lies between the smallest and largest value, so the interval does too.
    half_width is None: the interval is not symmetric.
    """
    values = np.asarray(values, dtype=np.float64)
    weights = np.ones_like(values) if weights is None else np.asarray(weights, dtype=np.float64)
    keep = np.isfinite(values)
    values, weights = values[keep], weights[keep]
    n = len(values)
    if n == 0:
        return {"mean": None, "half_width": None, "lo": None, "hi": None, "n": 0}
    def statistic(idx):
        return resampled_statistic(values, weights, rms, idx)

    centre = float(statistic(np.arange(n)))
    if n == 1:
        return {"mean": centre, "half_width": None, "lo": centre, "hi": centre, "n": 1}
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    draws = statistic(rng.integers(0, n, size=(resamples, n)))
    tail = (1 - confidence) / 2
    lo, hi = np.quantile(draws, [tail, 1 - tail])
    return {"mean": centre, "half_width": None, "lo": float(lo), "hi": float(hi), "n": n}


def across_interval(values, kind: str) -> dict:
    """The interval across subjects of their aggregates (report.interval)."""
    if kind == "t":
        return t_interval(values)
    if kind == "bootstrap":
        return bootstrap_interval(values)
    raise ValueError(f"interval must be one of {INTERVALS}, got {kind!r}")


def wilcoxon_min_p(n: int) -> float:
    """The smallest two-sided p a Wilcoxon signed-rank test can give with n paired subjects: the
    exact null puts 1/2^n on each sign pattern, and only "all differences one way" is as extreme
    as it gets, on either side."""
    return min(1.0, 2.0 / 2 ** n)


def holm(pvalues: dict) -> dict:
    """Holm's step-down adjustment of several p-values (None entries are left out and kept None).

    The k-th smallest of m p-values is multiplied by (m - k + 1), running maxima keep the order,
    and nothing exceeds 1; it controls the family-wise error rate without assuming independence.
    """
    known = sorted(((p, key) for key, p in pvalues.items() if p is not None), key=lambda item: item[0])
    m, running, out = len(known), 0.0, {key: None for key in pvalues}
    for k, (p, key) in enumerate(known):
        running = max(running, min(1.0, (m - k) * p))
        out[key] = running
    return out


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
