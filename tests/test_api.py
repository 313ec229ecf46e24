"""The Python API: the notebook example of docs/PYTHON_API.md runs, and its results agree with the records on disk."""
from __future__ import annotations

import json
import subprocess
import sys
from collections import defaultdict

import numpy as np
import pytest

import fewshotgait
from fewshotgait.api import override_strings
from fewshotgait.errors import FewShotGaitError
from fewshotgait.config import parse_assignment


def raw_records(path):
    return [json.loads(line) for line in (path / "records.jsonl").read_text().splitlines()]


def test_the_api_example_runs_and_prints_what_it_says(api_example_run):
    run = api_example_run["run"]
    assert isinstance(run, fewshotgait.Run) and run.failures == []
    assert run.path == (api_example_run["where"] / "results" / "notebook").resolve()
    printed = api_example_run["printed"]
    assert "records;" in printed and "tl: gait-phase accuracy" in printed and "de: gait-phase accuracy" in printed
    for name in ("table_s2.md", "fig_s2.png", "summary.json", "table_deployment.md"):
        assert (api_example_run["where"] / "results" / "notebook" / name).is_file()


def test_load_run_is_the_records_file_as_columns(api_example_run):
    path = api_example_run["where"] / "results" / "notebook"
    table = fewshotgait.load_run(path)
    raw = raw_records(path)
    # 3 folds x 2 methods x 1 repeat, each scoring every trial x 2 lengths x 3 step counts
    assert table.num_rows == len(raw)
    assert table.column("phase_accuracy").to_pylist() == [r["metrics"]["phase_accuracy"] for r in raw]
    assert table.column("deploy_parameters").to_pylist() == [r["timing"]["deployment"]["parameters"] for r in raw]
    assert set(table.column("method").to_pylist()) == {"de", "tl"}


def test_summary_means_are_the_per_condition_subject_means_computed_by_hand(api_example_run):
    path = api_example_run["where"] / "results" / "notebook"
    tables = fewshotgait.summary(path)
    assert {"s1", "s2", "s3_subjects", "s3_modes", "summary", "deployment", "confusion"} <= set(tables)
    # S2 column "4" is 3.5 s of calibration and 4 steps: pool each subject's windows within each
    # condition unit (a treadmill trial id without its repeat number, or a stair trial), average its
    # units (report.aggregate "per_condition", the default), then average subjects.
    correct, total = defaultdict(float), defaultdict(float)
    for r in raw_records(path):
        if r["calibration_seconds"] == 3.5 and r["steps"] == 4:
            unit = r["task"].rsplit("_", 1)[0] if r["mode"] in ("LW", "RA", "RD") else r["task"]
            key = (r["method"], r["subject"], unit)
            correct[key] += r["metrics"]["phase_accuracy"] * r["metrics"]["n"]
            total[key] += r["metrics"]["n"]
    per_subject = defaultdict(list)
    for (method, subject, mode), c in correct.items():
        per_subject[(method, subject)].append(c / total[(method, subject, mode)])
    for row in tables["s2"].to_pylist():
        if row["metric"] == "phase_accuracy" and row["column"] == "4":
            by_hand = np.mean([np.mean(v) for k, v in per_subject.items() if k[0] == row["method"]])
            assert row["mean"] == pytest.approx(by_hand, abs=1e-12)
            assert 0 <= row["lo"] <= row["mean"] <= row["hi"] <= 1


def test_overrides_become_set_strings_that_parse_back():
    strings = override_strings({"grid": {"steps": [0, 1]}, "run.methods": ["de"], "maml.lr": 1e-3,
                                "tune.use_tuned": False, "run.folds": "all"})
    parsed = dict((".".join(k), v) for k, v in map(parse_assignment, strings))
    assert parsed == {"grid.steps": [0, 1], "run.methods": ["de"], "maml.lr": 1e-3, "tune.use_tuned": False,
                      "run.folds": "all"}


def test_an_in_memory_dataset_is_named_in_the_manifest(api_example_run):
    run = api_example_run["run"]
    assert run.config.data.source == f"memory:{api_example_run['data'].name}"
    from fewshotgait.data.datasets import dataset_for

    with pytest.raises(FewShotGaitError, match="in-memory dataset"):
        dataset_for(run.config)


def test_load_run_refuses_a_folder_that_is_not_a_run(tmp_path):
    with pytest.raises(FewShotGaitError, match="not a fewshotgait run folder"):
        fewshotgait.load_run(tmp_path)


def test_unknown_simulator_setting_is_refused():
    with pytest.raises(FewShotGaitError, match="unknown simulator setting 'stairs'"):
        fewshotgait.simulate(subjects=2, stairs=3)


def test_import_and_help_do_not_load_torch():
    code = ("import sys, fewshotgait\nfrom fewshotgait.cli import main\n"
            "try:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
            "print('TORCH' if 'torch' in sys.modules else 'LIGHT')")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert proc.stdout.strip().splitlines()[-1] == "LIGHT"
