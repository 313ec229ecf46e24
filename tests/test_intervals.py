"""Honest intervals: bounded accuracy intervals, the Wilcoxon floor with n subjects, Holm's adjustment."""
from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy import stats

from fewshotgait.config.sections import ReportSettings
from fewshotgait.report.statistics import bootstrap_interval, holm, t_interval, wilcoxon_min_p
from fewshotgait.report.tables import build

# The report settings these tests read, with the readings of a manifest from before the keys
# (config.upgrade: aggregate "pooled", interval "bootstrap", confusion "windows").
REPORT = ReportSettings(s1_steps=4, s2_calibration_seconds=3.5, s3_calibration_seconds=3.5, s3_steps=4,
                        confusion_steps=2, aggregate="pooled", interval="bootstrap", confusion="windows")


def test_bootstrap_stays_in_the_values_range_where_t_leaves_0_1():
    # The case: four subjects, one far from the others (a mode accuracy near chance).
    values = [1.0, 0.02, 0.0, 0.98]
    t = t_interval(values)
    assert t["lo"] < 0 and t["hi"] > 1  # the Student-t interval leaves [0, 1]
    b = bootstrap_interval(values)
    assert min(values) <= b["lo"] <= b["mean"] <= b["hi"] <= max(values)
    assert b["mean"] == pytest.approx(np.mean(values)) and b["n"] == 4 and b["half_width"] is None


def test_bootstrap_matches_scipy_percentile_bootstrap():
    rng = np.random.default_rng(5)
    values = rng.beta(8, 2, size=9)
    ours = bootstrap_interval(values, resamples=20000)
    ref = stats.bootstrap((values,), np.mean, method="percentile", n_resamples=20000,
                          random_state=np.random.default_rng(1)).confidence_interval
    # Two independent Monte-Carlo estimates of the same quantiles.
    assert ours["lo"] == pytest.approx(ref.low, abs=0.006)
    assert ours["hi"] == pytest.approx(ref.high, abs=0.006)


def test_weighted_bootstrap_point_is_pooled_and_rms_is_pooled_rmse():
    acc, n = np.array([0.9, 0.5, 0.2]), np.array([1000, 100, 10])
    b = bootstrap_interval(acc, weights=n)
    assert b["mean"] == pytest.approx((acc * n).sum() / n.sum())
    rmse = np.array([2.0, 5.0, 20.0])
    r = bootstrap_interval(rmse, weights=n, rms=True)
    assert r["mean"] == pytest.approx(np.sqrt((n * rmse ** 2).sum() / n.sum()))
    assert 2.0 <= r["lo"] <= r["hi"] <= 20.0


def test_one_value_has_a_zero_width_interval():
    b = bootstrap_interval([0.7])
    assert b["lo"] == b["hi"] == b["mean"] == 0.7


@pytest.mark.parametrize("n", [3, 4, 5, 6, 8])
def test_wilcoxon_floor_equals_scipy_exact_at_the_most_extreme_data(n):
    # Every difference one way, distinct magnitudes: the most extreme outcome there is.
    a = np.arange(1, n + 1) * 0.01 + 0.5
    b = np.full(n, 0.5)
    assert stats.wilcoxon(a, b, method="exact").pvalue == pytest.approx(wilcoxon_min_p(n))
    assert (wilcoxon_min_p(n) < 0.05) == (n >= 6)


def test_holm_by_hand_and_against_bonferroni_bounds():
    adjusted = holm({"a": 0.01, "b": 0.04, "c": 0.03, "best": None})
    # sorted 0.01, 0.03, 0.04 -> 3 x 0.01 = 0.03, max(0.03, 2 x 0.03) = 0.06, max(0.06, 1 x 0.04) = 0.06
    assert adjusted == {"a": pytest.approx(0.03), "c": pytest.approx(0.06), "b": pytest.approx(0.06), "best": None}
    rng = np.random.default_rng(0)
    for _ in range(50):
        ps = dict(enumerate(rng.random(5) ** 3))
        out = holm(ps)
        for k, p in ps.items():  # never below the raw p, never above Bonferroni
            assert p - 1e-15 <= out[k] <= min(1.0, 5 * p) + 1e-15
        order = sorted(ps, key=ps.get)
        assert all(out[i] <= out[j] for i, j in itertools.pairwise(order))  # order preserved


def records_for(values_by_method: dict[str, list[float]]) -> list[dict]:
    out = []
    for method, values in values_by_method.items():
        for s, v in enumerate(values):
            for task, shift in (("T0", 0.0), ("T1", -0.01)):
                acc = min(1.0, max(0.0, v + shift))
                out.append({"fold": f"S{s}", "subject": f"S{s}", "method": method, "protocol": "task",
                            "calibration_seconds": 3.5, "steps": 4, "repeat": 0, "task": task, "mode": "LW",
                            "status": "ok", "confusion": [[0] * 4] * 4,
                            "metrics": {"phase_accuracy": acc, "mode_accuracy": acc, "incline_rmse": 10 * (1 - acc),
                                        "n": 100}})
    return out


def test_tables_keep_accuracy_in_0_1_and_name_the_interval():
    records = records_for({"maml": [1.0, 0.02, 0.01, 0.98], "tl": [0.9, 0.8, 0.85, 0.95]})
    bundle = build(records, REPORT)
    for table in bundle.tables.values():
        assert any("bootstrap" in note for note in table.notes)
        for metric in ("phase_accuracy", "mode_accuracy"):
            for cells in table.cells[metric].values():
                for cell in cells.values():
                    assert 0.0 <= cell["lo"] <= cell["hi"] <= 1.0
    t_bundle = build(records, REPORT.replace(interval="t"))
    assert t_bundle.tables["s3_subjects"].cells["mode_accuracy"]["maml"]["Average"]["lo"] < 0  # the old way
    assert any("Student-t" in note for note in t_bundle.tables["s3_modes"].notes)


def test_summary_warns_that_4_subjects_cannot_reach_0_05_and_adjusts_by_holm():
    records = records_for({"a": [0.9, 0.92, 0.95, 0.97], "b": [0.5, 0.6, 0.7, 0.8], "c": [0.85, 0.9, 0.93, 0.96]})
    summary = build(records, REPORT).summary
    assert summary["wilcoxon"] == {"subjects": 4, "min_p": 0.125, "can_reach_0_05": False}
    assert any("cannot reach 0.05" in note for note in summary["notes"])
    block = summary["metrics"]["phase_accuracy"]
    assert block["best"] == "a"
    raw = {m: v["wilcoxon_p_vs_best"] for m, v in block["methods"].items()}
    assert raw["b"] == pytest.approx(0.125)  # all four differences one way: the floor
    assert {m: v["wilcoxon_p_holm"] for m, v in block["methods"].items()} == holm(raw)
    six = records_for({"a": [0.9, 0.92, 0.95, 0.97, 0.91, 0.93], "b": [0.5, 0.6, 0.7, 0.8, 0.55, 0.65]})
    summary6 = build(six, REPORT).summary
    assert summary6["wilcoxon"]["can_reach_0_05"] and not any("cannot" in n for n in summary6["notes"])
