"""report.aggregate: the paper's pooled metrics (correct / total over a subject's windows) vs per-trial means."""
from __future__ import annotations

import numpy as np
import pytest

from fewshotgait.config.sections import ReportSettings
from fewshotgait.config.upgrade import manifest_config
from fewshotgait.report.aggregation import aggregate
from fewshotgait.report.tables import build

# The report settings these tests read, with the readings of a manifest from before the keys
# (config.upgrade: aggregate "pooled", interval "bootstrap", confusion "windows").
REPORT = ReportSettings(s1_steps=4, s2_calibration_seconds=3.5, s3_calibration_seconds=3.5, s3_steps=4,
                        confusion_steps=2, aggregate="pooled", interval="bootstrap", confusion="windows")


def windows_to_records(rng, subject, method, trials):
    """Records of one subject from per-window truth: (mode, n windows, P(correct), incline error sd) per trial.

    Returns the records and the raw per-window arrays from which the pooled truth is computed directly."""
    records, raw = [], {"phase": [], "mode": [], "err": [], "trial_mode": []}
    for index, (mode, n, p, sd) in enumerate(trials):
        phase_ok = rng.random(n) < p
        mode_ok = rng.random(n) < p * 0.9
        err = rng.normal(0.0, sd, n)
        raw["phase"].append(phase_ok)
        raw["mode"].append(mode_ok)
        raw["err"].append(err)
        raw["trial_mode"].append(np.full(n, mode))
        records.append({"fold": subject, "subject": subject, "method": method, "protocol": "task",
                        "calibration_seconds": 3.5, "steps": 4, "repeat": 0, "task": f"T{index}", "mode": mode,
                        "status": "ok", "confusion": [[0] * 4] * 4,
                        "metrics": {"phase_accuracy": phase_ok.mean(), "mode_accuracy": mode_ok.mean(),
                                    "incline_rmse": float(np.sqrt(np.mean(err ** 2))), "n": n}})
    return records, {k: np.concatenate(v) for k, v in raw.items()}


@pytest.fixture
def dataset():
    rng = np.random.default_rng(3)
    # Long treadmill trials that go well, short stair trials that go badly: pooling and per-trial means differ.
    shape = [("LW", 2000, 0.9, 2.0), ("RA", 1800, 0.85, 3.0), ("SA", 60, 0.3, 20.0), ("SD", 50, 0.2, 25.0)]
    records, raws = [], {}
    for s in range(5):
        for method, shift in (("de", 0.0), ("tl", 0.05)):
            trials = [(m, n + 7 * s, min(p + shift, 0.99), sd) for m, n, p, sd in shape]
            rec, raw = windows_to_records(rng, f"S0{s}", method, trials)
            records += rec
            raws[(method, f"S0{s}")] = raw
    return records, raws


def test_pooled_equals_correct_over_total_and_pooled_rmse(dataset):
    records, raws = dataset
    bundle = build(records, REPORT.replace(aggregate="pooled"))
    table = bundle.tables["s3_subjects"]
    for (method, subject), raw in raws.items():
        cells = {m: table.cells[m][method][subject]["mean"] for m in table.cells}
        assert cells["phase_accuracy"] == pytest.approx(raw["phase"].mean(), abs=1e-12)
        assert cells["mode_accuracy"] == pytest.approx(raw["mode"].mean(), abs=1e-12)
        assert cells["incline_rmse"] == pytest.approx(np.sqrt(np.mean(raw["err"] ** 2)), abs=1e-9)
    # Averages: the mean across subjects of those pooled values.
    for method in ("de", "tl"):
        truth = np.mean([raws[(method, f"S0{s}")]["phase"].mean() for s in range(5)])
        assert table.cells["phase_accuracy"][method]["Average"]["mean"] == pytest.approx(truth, abs=1e-12)
    # Per mode: pooled within the mode, then across subjects.
    modes = bundle.tables["s3_modes"]
    for mode in ("LW", "SA"):
        truth = np.mean([np.sqrt(np.mean(raws[("de", f"S0{s}")]["err"][raws[("de", f"S0{s}")]["trial_mode"] == mode] ** 2))
                         for s in range(5)])
        assert modes.cells["incline_rmse"]["de"][mode]["mean"] == pytest.approx(truth, abs=1e-9)
    assert bundle.aggregate == "pooled" and bundle.summary["aggregate"] == "pooled"
    assert any("pooled" in note for note in table.notes)


def test_per_task_is_the_plain_mean_and_differs_from_pooled(dataset):
    records, _ = dataset
    pooled = build(records, REPORT.replace(aggregate="pooled")).tables["s3_subjects"]
    per_task = build(records, REPORT.replace(aggregate="per_task")).tables["s3_subjects"]
    chosen = [r for r in records if r["method"] == "de" and r["subject"] == "S00"]
    assert per_task.cells["phase_accuracy"]["de"]["S00"]["mean"] == pytest.approx(
        np.mean([r["metrics"]["phase_accuracy"] for r in chosen]), abs=1e-12)
    # Stair trials are < 3% of the windows but a quarter of the trials: per-task accuracy is much lower.
    assert pooled.cells["phase_accuracy"]["de"]["S00"]["mean"] - per_task.cells["phase_accuracy"]["de"]["S00"]["mean"] > 0.1
    # Equal trial weights let the short, bad stair trials dominate the per-task RMSE here.
    rmse = np.array([r["metrics"]["incline_rmse"] for r in chosen])
    n = np.array([r["metrics"]["n"] for r in chosen])
    assert per_task.cells["incline_rmse"]["de"]["S00"]["mean"] == pytest.approx(rmse.mean(), abs=1e-12)
    # Weighted by windows, a mean of per-trial RMSEs never exceeds the pooled RMSE (Jensen).
    assert (n * rmse).sum() / n.sum() <= pooled.cells["incline_rmse"]["de"]["S00"]["mean"] + 1e-12
    # Manifests written before report.aggregate existed get the paper's definition (config.upgrade).
    assert manifest_config({"schema_version": 1, "config": {"report": {}}}).report.aggregate == "pooled"


def test_unknown_aggregation_is_refused():
    from fewshotgait.errors import ConfigError
    from fewshotgait.config import resolve
    from fewshotgait.harness.registry import discover

    with pytest.raises(ConfigError, match="report.aggregate"):
        resolve({}, ["report.aggregate=mean"], discover())
    with pytest.raises(ValueError):
        aggregate([{"metrics": {"phase_accuracy": 1.0, "n": 3}}], "phase_accuracy", "median")


def test_mode_mean_weighs_every_mode_the_same(dataset):
    """The default: pooled within each mode from the raw windows, then the plain mean over modes."""
    records, raws = dataset
    bundle = build(records, REPORT.replace(aggregate="mode_mean"))
    table = bundle.tables["s3_subjects"]
    for (method, subject), raw in raws.items():
        modes = np.unique(raw["trial_mode"])
        phase = np.mean([raw["phase"][raw["trial_mode"] == m].mean() for m in modes])
        rmse = np.mean([np.sqrt(np.mean(raw["err"][raw["trial_mode"] == m] ** 2)) for m in modes])
        cell = table.cells["phase_accuracy"][method][subject]
        assert cell["mean"] == pytest.approx(phase, abs=1e-12)
        assert cell["lo"] <= cell["mean"] <= cell["hi"]
        assert table.cells["incline_rmse"][method][subject]["mean"] == pytest.approx(rmse, abs=1e-9)
    # the short, bad stair trials now weigh half: far below the window-pooled value
    pooled = build(records, REPORT.replace(aggregate="pooled")).tables["s3_subjects"]
    assert pooled.cells["phase_accuracy"]["de"]["S00"]["mean"] - table.cells["phase_accuracy"]["de"]["S00"]["mean"] > 0.2
    # within one mode, mode_mean is pooled: the per-mode columns agree
    other = build(records, REPORT.replace(aggregate="pooled")).tables["s3_modes"]
    for mode in ("LW", "SA"):
        assert other.cells["incline_rmse"]["tl"][mode]["mean"] == pytest.approx(
            bundle.tables["s3_modes"].cells["incline_rmse"]["tl"][mode]["mean"], abs=1e-12)
    assert bundle.aggregate == "mode_mean" and any("mean over the modes" in n for n in table.notes)


@pytest.mark.parametrize("how", ["pooled", "per_condition", "mode_mean"])
def test_a_subject_of_one_unit_reads_its_pooled_value_in_its_column(how):
    """A subject whose trials are all one condition unit (IPOL: level walking only) with trials of
    different lengths: its column in the per-subject table is correct / total over its windows, the
    same number that its aggregate (and so the table's Average) uses; not the mean over trials."""
    from fewshotgait.report.aggregation import within_subject_bootstrap

    rng = np.random.default_rng(7)
    records, raw = windows_to_records(rng, "S17", "maml", [("LW", 81, 0.43, 2.0), ("LW", 21, 0.9, 2.0)])
    for index, record in enumerate(records):  # IPOL's trial names: level walking is one condition unit
        record["task"] = f"LW_{index + 1}"
    truth = raw["phase"].mean()
    plain = np.mean([r["metrics"]["phase_accuracy"] for r in records])
    assert abs(truth - plain) > 0.05  # the two readings differ here, so the check can fail
    cell = within_subject_bootstrap(records, "phase_accuracy", how)
    assert cell["mean"] == pytest.approx(truth, abs=1e-12)
    assert cell["mean"] == pytest.approx(aggregate(records, "phase_accuracy", how), abs=1e-12)
    assert cell["lo"] <= cell["mean"] <= cell["hi"]
    rmse = within_subject_bootstrap(records, "incline_rmse", how)["mean"]
    assert rmse == pytest.approx(np.sqrt(np.mean(raw["err"] ** 2)), abs=1e-9)  # pooled squared errors
