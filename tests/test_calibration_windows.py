"""run.calibration_windows: which windows a calibration segment of F frames gives, in closed form.

reach_back: F windows (one per labelled frame), the first reaching k-1 frames before the segment: the
signal used spans F + k - 1 frames. inside: the F - k + 1 windows wholly inside the segment: the
signal used is the segment's F frames. Either way the evaluation windows touch none of those frames,
so they are every window of the trial but the F + 2(k-1) (reach_back) or F + k - 1 (inside) that
touch the span, less those cut off by the trial's ends.
"""
from __future__ import annotations

import numpy as np
import pytest

from fewshotgait.errors import ConfigError
from fewshotgait.harness.cells import Harness
from fewshotgait.config import read_suite, resolve
from fewshotgait.harness.registry import discover
from fewshotgait.results.run_folder import RunFolder
from pathlib import Path

TINY = Path(__file__).parent / "suites" / "tiny.toml"


def harness(tmp_path, dataset, reading, lengths="[1.5, 3.5]"):
    registry = discover()
    suite, _ = read_suite(str(TINY))
    config = resolve(suite, [f"run.calibration_windows={reading}", f"grid.calibration_seconds={lengths}",
                             "run.eval_stride=1"], registry)
    return Harness(config, registry, dataset, RunFolder(tmp_path / reading))


@pytest.mark.parametrize("reading", ["reach_back", "inside"])
def test_window_counts_and_frame_spans(tmp_path, harness_dataset, reading):
    h = harness(tmp_path, harness_dataset, reading)
    k, fs = h.window, harness_dataset.fs_hz
    checked = 0
    for fold in h.folds:
        for repeat in (0, 1):
            points, _ = h.points(fold, repeat)
            for p in points:
                frames = round(p.calibration_seconds * fs)
                windows = frames if reading == "reach_back" else frames - (k - 1)
                assert len(p.calibration) == windows
                assert np.array_equal(p.calibration, np.arange(p.calibration[0], p.calibration[0] + windows))
                first, last = p.calibration[0] - (k - 1), p.calibration[-1]  # the signal the windows use
                assert last - first + 1 == (frames + k - 1 if reading == "reach_back" else frames)
                assert p.task.start <= first and last < p.task.stop
                # Evaluation: every window of the trial that touches no frame of [first, last].
                ends = p.task.window_ends(k)
                touching = np.arange(max(first, ends[0]), min(last + k - 1, ends[-1]) + 1)
                assert len(p.evaluation) == len(ends) - len(touching)
                assert not np.any((p.evaluation >= first) & (p.evaluation - (k - 1) <= last))
                checked += 1
    assert checked


def test_inside_uses_k_minus_1_fewer_windows_at_the_same_length(tmp_path, harness_dataset):
    reach = harness(tmp_path, harness_dataset, "reach_back")
    inside = harness(tmp_path, harness_dataset, "inside")
    fold = reach.folds[0]
    a, b = reach.points(fold, 0)[0][0], inside.points(fold, 0)[0][0]
    assert a.calibration_seconds == b.calibration_seconds
    assert len(a.calibration) - len(b.calibration) == reach.window - 1


def test_a_length_too_short_for_inside_is_refused_in_one_line(tmp_path, harness_dataset):
    h = harness(tmp_path, harness_dataset, "inside", "[0.3]")  # 30 frames < one 50-frame window
    with pytest.raises(ConfigError, match=r"0\.3 s is 30 frames, shorter than one window \(50 frames\)"):
        h.plan()
    harness(tmp_path, harness_dataset, "reach_back", "[0.3]").plan()  # the default reading serves it


def test_an_unknown_reading_is_refused():
    suite, _ = read_suite(str(TINY))
    with pytest.raises(ConfigError, match="run.calibration_windows: expected one of reach_back, inside"):
        resolve(suite, ["run.calibration_windows=outside"], discover())
