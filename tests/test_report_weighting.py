"""Condition units, diverged points, the paper's interval and the confusion weighting (issue 22),
each against numbers computed by hand from the records."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from fewshotgait.config.sections import ReportSettings
from fewshotgait.config.upgrade import manifest_config
from fewshotgait.report.aggregation import condition_unit
from fewshotgait.report.tables import build
from fewshotgait.results.metrics import diverged_score

DIVERGED_SCORE = diverged_score()

# The report settings these tests read, with the readings of a manifest from before the keys
# (config.upgrade: aggregate "pooled", interval "bootstrap", confusion "windows").
REPORT = ReportSettings(s1_steps=4, s2_calibration_seconds=3.5, s3_calibration_seconds=3.5, s3_steps=4,
                        confusion_steps=4, aggregate="pooled", interval="bootstrap", confusion="windows")


def record(subject, task, mode, phase, n, method="de", status="ok", confusion=None):
    out = {"fold": subject, "subject": subject, "method": method, "protocol": "task", "calibration_seconds": 3.5,
           "steps": 4, "repeat": 0, "task": task, "mode": mode, "lr": 0.01, "status": status}
    if status == "ok":
        out["metrics"] = {"phase_accuracy": phase, "mode_accuracy": phase, "incline_rmse": 2.0, "n": n}
        out["confusion"] = confusion or [[n, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]]
    else:
        out["metrics"] = out["confusion"] = None
    return out


def test_condition_units_pool_treadmill_repeats_and_keep_stair_trials_apart():
    assert condition_unit({"task": "RA_5deg_0.9mps_2", "mode": "RA"}) == "RA_5deg_0.9mps"
    assert condition_unit({"task": "LW_0deg_1.3mps_1", "mode": "LW"}) == "LW_0deg_1.3mps"
    assert condition_unit({"task": "SA_33deg_4", "mode": "SA"}) == "SA_33deg_4"
    assert condition_unit({"task": "walk", "mode": "LW"}) == "walk"


def subject_records(subject, method="de"):
    # two trials of one LW condition (pooled: (0.9*100 + 0.7*300) / 400 = 0.75), one stair trial 0.5
    return [record(subject, "LW_0deg_0.9mps_1", "LW", 0.9, 100, method),
            record(subject, "LW_0deg_0.9mps_2", "LW", 0.7, 300, method),
            record(subject, "SA_33deg_1", "SA", 0.5, 20, method)]


def test_per_condition_is_the_mean_over_units_of_the_pooled_unit_values():
    records = subject_records("S01") + subject_records("S02")
    built = build(records, REPORT.replace(aggregate="per_condition"))
    cell = built.tables["s3_subjects"].cells["phase_accuracy"]["de"]["S01"]
    assert cell["mean"] == pytest.approx((0.75 + 0.5) / 2)


def test_a_diverged_point_counts_as_tune_lr_scores_it_and_is_counted():
    diverged = record("S02", "SA_33deg_1", "SA", None, None, status="diverged")
    records = subject_records("S01") + subject_records("S02")[:2] + [diverged]
    built = build(records, REPORT.replace(aggregate="per_condition"))
    table = built.tables["s3_subjects"]
    # S02's stair unit scores accuracy 0 (it weighs as one unit): (0.75 + 0) / 2
    assert table.cells["phase_accuracy"]["de"]["S02"]["mean"] == pytest.approx(0.375)
    assert table.cells["incline_rmse"]["de"]["S02"]["mean"] == pytest.approx((2.0 + DIVERGED_SCORE["incline_rmse"]) / 2)
    average = table.cells["phase_accuracy"]["de"]["Average"]
    assert average["mean"] == pytest.approx((0.625 + 0.375) / 2) and average["diverged"] == 1
    assert any("Diverged points" in note and "de 1 point (1 subject)" in note for note in table.notes)
    assert DIVERGED_SCORE == {"phase_accuracy": 0.0, "mode_accuracy": 0.0, "incline_rmse": 90.0}
    from fewshotgait.tuning.objective import point_values

    assert point_values(diverged) == DIVERGED_SCORE  # the same rule as tune-lr's objective


def test_the_papers_interval_is_a_t_interval_over_subject_x_unit_values():
    rng = np.random.default_rng(0)
    records, units = [], []
    for s in range(4):
        for u in range(3):
            value = float(rng.uniform(0.6, 0.9))
            records.append(record(f"S0{s}", f"LW_0deg_{u}mps_1", "LW", value, 100))
            units.append(value)
    built = build(records, REPORT.replace(aggregate="per_condition", interval="paper"))
    cell = built.tables["s3_subjects"].cells["phase_accuracy"]["de"]["Average"]
    half = stats.t.ppf(0.975, len(units) - 1) * np.std(units, ddof=1) / math.sqrt(len(units))
    assert cell["n"] == 12 and cell["half_width"] == pytest.approx(half)
    assert cell["mean"] == pytest.approx(np.mean(units))  # equal units per subject: the same centre
    subjects = [np.mean(units[3 * s:3 * s + 3]) for s in range(4)]
    across = stats.t.ppf(0.975, 3) * np.std(subjects, ddof=1) / 2
    assert cell["across_subjects"]["half_width"] == pytest.approx(across)
    assert any("not speak for new subjects" in n for n in built.tables["s3_subjects"].notes)


def test_confusion_per_condition_normalises_each_unit_then_averages():
    big = [[900, 100, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]]  # a 1000-window treadmill unit: 0.9 right
    small = [[5, 5, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]]  # a 10-window stair unit: 0.5 right
    records = [record("S01", "LW_0deg_0.9mps_1", "LW", 0.9, 1000, confusion=big),
               record("S01", "SA_33deg_1", "SA", 0.5, 10, confusion=small)]
    weighted = build(records, REPORT.replace(confusion="per_condition")).confusion["de"]
    assert weighted[0][:2] == pytest.approx([(0.9 + 0.5) / 2, (0.1 + 0.5) / 2])
    summed = build(records, REPORT.replace(confusion="windows")).confusion["de"]
    assert summed[0][:2] == [905, 105]
    assert build(records, REPORT).confusion["de"] == summed  # REPORT reads as a manifest without the key


def test_new_defaults_and_what_a_missing_key_means():
    report = ReportSettings()
    assert (report.aggregate, report.interval, report.confusion) == ("per_condition", "bootstrap", "per_condition")
    # A schema-1 manifest without the keys reads as the reports of before read it (config.upgrade).
    old = {"schema_version": 1, "config": {"report": {"s1_steps": 4}}}
    upgraded = manifest_config(old).report
    assert (upgraded.aggregate, upgraded.interval, upgraded.confusion) == ("pooled", "bootstrap", "windows")
    kept = manifest_config({"schema_version": 1, "config": {"report": {"aggregate": "mode_mean"}}}).report
    assert kept.aggregate == "mode_mean" and kept.confusion == "windows"  # what it holds, it keeps


def test_every_interval_kind_is_named_and_an_html_report_under_paper_renders(cli, tmp_path):
    """report.interval = "paper" once had no caption text, so the HTML page raised a KeyError."""
    import json
    import shutil
    from pathlib import Path

    from fewshotgait.config import INTERVAL_KINDS
    from fewshotgait.report.aggregation import INTERVAL_NAMES

    assert set(INTERVAL_NAMES) == set(INTERVAL_KINDS)
    run = tmp_path / "run"
    shutil.copytree(Path(__file__).resolve().parent / "data" / "run_before_layout", run)
    manifest = json.loads((run / "manifest.json").read_text())
    manifest["config"]["report"]["interval"] = "paper"
    (run / "manifest.json").write_text(json.dumps(manifest))
    result = cli("report", run, "--format", "html", "--out", tmp_path / "page.html")
    assert result.exit_code == 0, result.output
    assert "the paper&#x27;s unit interval" in (tmp_path / "page.html").read_text() or \
        "the paper's unit interval" in (tmp_path / "page.html").read_text()
