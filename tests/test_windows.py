"""Windows, tasks and folds against hand-computed truths on the tiny dataset."""
from __future__ import annotations

import numpy as np
import pytest

from fewshotgait.data.windows import WindowedData, calibration_split, leave_one_subject_out, sample_support_query
from fewshotgait.errors import DataError

K = 100


def test_window_is_the_previous_k_frames_and_label_is_the_last(tiny_dataset):
    data = WindowedData(tiny_dataset, K)
    for task in (data.tasks[0], data.tasks[5]):
        trial = tiny_dataset.trials[task.index]
        ends = task.window_ends(K)
        assert ends[0] == task.start + K - 1 and ends[-1] == task.stop - 1
        picks = ends[[0, 17, len(ends) - 1]]
        x = data.inputs(picks)
        mode, phase, incline = data.labels(picks)
        for row, end in enumerate(picks):
            local = end - task.start
            np.testing.assert_array_equal(x[row].numpy(), trial.signals[local - K + 1: local + 1].T)
            assert phase[row] == trial.phase[local] and mode[row] == trial.mode[local]
            assert incline[row] == trial.incline_deg[local]


def test_windows_are_views_not_copies(tiny_dataset):
    data = WindowedData(tiny_dataset, K)
    assert data._windows.untyped_storage().data_ptr() == data.signals.untyped_storage().data_ptr()


def test_folds_are_disjoint_by_subject_and_cover_everyone(tiny_dataset):
    subjects = tiny_dataset.subjects
    folds = leave_one_subject_out(subjects)
    assert [f.held_out for f in folds] == subjects
    for fold in folds:
        assert fold.held_out not in fold.train_subjects
        assert set(fold.train_subjects) | {fold.held_out} == set(subjects)
    with pytest.raises(DataError, match="unknown subject"):
        leave_one_subject_out(subjects, ["S09"])


def test_support_and_query_are_distinct_windows_of_the_task(tiny_dataset):
    data = WindowedData(tiny_dataset, K)
    task = data.tasks[2]
    support, query = sample_support_query(task, K, 80, 120, np.random.default_rng(0))
    assert len(support) == 80 and len(query) == 120
    assert not set(support) & set(query)
    assert all(task.start + K - 1 <= e < task.stop for e in np.concatenate([support, query]))


@pytest.mark.parametrize("offset", [0, 60, 150])
def test_calibration_and_evaluation_share_no_frame(tiny_dataset, offset):
    data = WindowedData(tiny_dataset, K)
    task = data.tasks[4]
    first = task.start + K - 1 + offset
    calibration, evaluation = calibration_split(task, K, 35, first)
    assert len(calibration) == 35
    cal_frames = set(np.concatenate([np.arange(e - K + 1, e + 1) for e in calibration]))
    eval_frames = set(np.concatenate([np.arange(e - K + 1, e + 1) for e in evaluation]))
    assert not cal_frames & eval_frames
    # Every window of the trial that avoids the calibration span is evaluated (nothing dropped).
    all_ends = task.window_ends(K)
    expected = [e for e in all_ends if not set(range(e - K + 1, e + 1)) & cal_frames]
    np.testing.assert_array_equal(evaluation, expected)


def test_calibration_outside_trial_is_refused(tiny_dataset):
    data = WindowedData(tiny_dataset, K)
    task = data.tasks[0]
    with pytest.raises(DataError, match="outside the trial"):
        calibration_split(task, K, 350, task.start + K - 1)


def test_channel_stats_match_numpy(tiny_dataset):
    data = WindowedData(tiny_dataset, K)
    tasks = data.tasks_of(["S01", "S02"])
    mean, std = data.channel_stats(tasks)
    frames = np.concatenate([t.signals for t in tiny_dataset.trials if t.subject in ("S01", "S02")]).astype(np.float64)
    np.testing.assert_allclose(mean.numpy(), frames.mean(0), rtol=1e-6)
    np.testing.assert_allclose(std.numpy(), frames.std(0), rtol=1e-6)
