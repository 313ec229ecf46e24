"""Short trials: a subject that cannot serve a calibration length is left out of that grid point only.

The data look like a real set that validates cleanly: 9 subjects, three level-walking trials each,
5-7 s long. Whether a trial serves a length follows from the rule docs/PROTOCOL.md states (a segment
of c seconds plus run.min_evaluation_seconds of evaluation windows, each window k frames):
frames >= c * fs + 2 (k - 1) + min_evaluation_seconds * fs.
"""
from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys

import pytest

from fewshotgait.data.recordings import write_recordings
from fewshotgait.data.schema import Dataset
from fewshotgait.results.run_folder import RunFolder

# Frames of each subject's three trials (100 Hz): S01-S03 about 5 s, S04-S06 6 s, S07-S09 7 s.
LENGTHS = {**{f"S0{i}": [500, 520, 540] for i in (1, 2, 3)}, **{f"S0{i}": [600, 600, 620] for i in (4, 5, 6)},
           **{f"S0{i}": [680, 700, 700] for i in (7, 8, 9)}}
QUICK_FAST = ["--set", "run.methods=['de','ri']", "--set", "supervised.max_epochs=1",
              "--set", "supervised.samples_per_epoch=400", "--set", "supervised.validation_windows=200",
              "--set", "supervised.bn_stat_windows=500"]


def serves(frames: int, seconds: float, window: int = 100, min_eval: float = 1.0, fs: float = 100.0) -> bool:
    return frames >= round(seconds * fs) + 2 * (window - 1) + round(min_eval * fs)


def short_walks(subjects=tuple(LENGTHS)) -> Dataset:
    from fewshotgait.data.simulator import SimulatorConfig, simulate

    full = simulate(SimulatorConfig(subjects=9, treadmill_seconds=7.5, treadmill_trials_per_condition=1,
                                    stair_trials=1), seed=3)
    trials = []
    for subject in subjects:
        walks = [t for t in full.trials_of(subject) if t.main_mode == "LW"]
        for trial, frames in zip(walks, LENGTHS[subject]):
            cut = {f.name: getattr(trial, f.name)[:frames] for f in dataclasses.fields(trial)
                   if f.name in ("signals", "mode", "phase", "incline_deg", "speed_mps", "time_s")}
            trials.append(dataclasses.replace(trial, **cut))
    return Dataset(name="short walks", fs_hz=full.fs_hz, channels=full.channels, trials=trials)


@pytest.fixture(scope="module")
def short_dir(tmp_path_factory):
    directory = tmp_path_factory.mktemp("short") / "rec"
    write_recordings(short_walks(), directory)
    return directory


def fewshotgait(*args):
    return subprocess.run([sys.executable, "-m", "fewshotgait.cli", *map(str, args)], capture_output=True,
                          text=True, env=os.environ, timeout=600)


def expected_serving(seconds: float) -> tuple[set[str], int]:
    fits = [(s, f) for s, lengths in LENGTHS.items() for f in lengths if serves(f, seconds)]
    return {s for s, _ in fits}, len(fits)


@pytest.mark.parametrize("suite,lengths", [(None, [1.0, 2.0, 3.0, 4.0, 5.0]), ("quick", [1.5, 2.5, 3.5])])
def test_validate_counts_who_can_serve_each_length(short_dir, suite, lengths):
    proc = fewshotgait("data", "validate", short_dir, "--json", *(["--suite", suite] if suite else []))
    assert proc.returncode == 0, proc.stderr
    rows = json.loads(proc.stdout)["calibration"]
    assert [r["calibration_seconds"] for r in rows] == lengths
    for row in rows:
        subjects, trials = expected_serving(row["calibration_seconds"])
        assert (row["subjects"], row["trials"]) == (len(subjects), trials), row
        assert set(row["subjects_left_out"]) == set(LENGTHS) - subjects
    # The set covers the interesting cases: every subject, some, none.
    assert {r["subjects"] for r in rows} >= ({9, 3} if suite else {9, 6, 3, 0})
    table = fewshotgait("data", "validate", short_dir, *(["--suite", suite] if suite else []))
    assert table.returncode == 0 and "Who can serve each calibration length" in table.stdout


def test_validate_warns_about_a_single_subject(tmp_path):
    directory = tmp_path / "one"
    write_recordings(short_walks(("S07",)), directory)
    proc = fewshotgait("data", "validate", directory)
    assert proc.returncode == 0, proc.stderr
    assert "single subject" in proc.stderr and "leave-one-subject-out needs at least 2" in proc.stderr


def test_quick_suite_runs_on_short_trials_leaving_subjects_out_of_points(short_dir, tmp_path):
    out = tmp_path / "run"
    folds = ["S01", "S04", "S07", "S08"]
    proc = fewshotgait("run", "--suite", "quick", "--data", short_dir, "--set", f"run.folds={folds}", *QUICK_FAST,
                       "--out", out)
    assert proc.returncode == 0, proc.stderr
    want = {(s, c) for s in folds for c in (1.5, 2.5, 3.5) if s not in expected_serving(c)[0]}
    assert want == {("S01", 2.5), ("S01", 3.5), ("S04", 3.5)}  # the data are as intended
    manifest = RunFolder(out).read_manifest()
    assert {(i["subject"], i["calibration_seconds"]) for i in manifest["left_out"]} == want
    records = RunFolder(out).read_records()
    have = {(r["subject"], r["calibration_seconds"]) for r in records}
    assert have == {(s, c) for s in folds for c in (1.5, 2.5, 3.5)} - want  # left out of those points only
    for subject, seconds in want:
        assert f"warning: subject {subject}: no trial is long enough for {seconds:g} s" in proc.stderr
    # the note sits in each table's caption, which rich wraps at the console width: compare words
    assert ("Left out (no trial long enough): 2.5 s calibration: S01; 3.5 s calibration: S01, S04"
            in " ".join(proc.stdout.split()))
    summary = json.loads((out / "summary.json").read_text())
    assert all("Left out" in " ".join(t["notes"]) for t in summary["tables"].values())


def test_a_point_with_fewer_than_two_subjects_is_refused(short_dir, tmp_path):
    out = tmp_path / "run"
    proc = fewshotgait("run", "--suite", "quick", "--data", short_dir, "--set", "run.folds=['S01','S04','S07']",
                       *QUICK_FAST, "--out", out)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert "no trial is long enough for 3.5 s" in proc.stderr and "subject S07 only" in proc.stderr
    assert not out.exists()
