"""Trials too short to be a meta-training task (HuGaDB's single stair flights, 1.7-6.5 s).

The truth for where a contiguous support may start is calibration_split itself: a place is usable
exactly when it leaves at least one window sharing no frame with the support (the query). Before
this rule a short trial failed a meta-learner's whole pre-training ("too few for a contiguous
support"), and a trial of medium length failed it at random, on the places that leave no query.
"""
from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import make_trial

from fewshotgait import model
from fewshotgait.data.schema import Dataset
from fewshotgait.data.windows import Task, WindowedData, calibration_split, contiguous_support_places
from fewshotgait.errors import DataError
from fewshotgait.model import ModelConfig
from fewshotgait.training import PretrainContext
from fewshotgait.training import meta as meta_module
from fewshotgait.training.meta import MetaSettings, meta_train
from fewshotgait.training.reptile import ReptileSettings, reptile_pretrain

pytestmark = pytest.mark.usefixtures("one_torch_thread")

TINY = __import__("pathlib").Path(__file__).resolve().parent / "suites" / "tiny.toml"
CFG = ModelConfig(window=20, conv_filters=3, kernel_size=3, feature_dim=6, head_hidden=4)
N_SUPPORT = 10


def places_by_calibration_split(task: Task, window: int, n: int) -> list[int]:
    usable = []
    for first in task.window_ends(window)[:max(0, len(task.window_ends(window)) - n + 1)]:
        try:
            calibration_split(task, window, n, int(first))
        except DataError:
            continue
        usable.append(int(first))
    return usable


@pytest.mark.parametrize("frames", [19, 20, 29, 30, 38, 39, 40, 49, 50, 58, 59, 60, 69, 70, 80, 200])
def test_the_usable_places_are_those_calibration_split_leaves_a_query_for(frames):
    window, n = 20, 10
    task = Task(0, "S01", "T1", "LW", 1000, 1000 + frames)
    places = contiguous_support_places(task, window, n)
    assert places.tolist() == places_by_calibration_split(task, window, n)
    windows = max(0, frames - window + 1)
    # None below n + window windows; every place from n + 2 x window windows on (the draw of before).
    if windows < n + window:
        assert len(places) == 0
    if windows >= n + 2 * window:
        assert places.tolist() == task.window_ends(window)[:windows - n + 1].tolist()


def dataset_with_short_trials() -> Dataset:
    # Window 20, support 10: a task needs 30 windows (49 frames). T0/T1 are long, T2 has 25 windows
    # (too short), T3 35 windows (usable at some places only).
    lengths = {"T0": 300, "T1": 260, "T2": 44, "T3": 54}
    trials = [make_trial(f"S0{s}", name, frames, mode=(s + i) % 5, seed=10 * s + i)
              for s in (1, 2) for i, (name, frames) in enumerate(lengths.items())]
    return Dataset(name="short", fs_hz=100.0, channels=[f"c{i}" for i in range(trials[0].signals.shape[1])],
                   trials=trials)


def context(data: WindowedData, settings) -> PretrainContext:
    mean, std = data.channel_stats(data.tasks)
    buffers = {**model.init_buffers(CFG), "input_mean": mean, "input_std": std}
    return PretrainContext(data, data.tasks, CFG, buffers, settings, seed=3)


def test_meta_training_draws_only_from_trials_that_can_be_a_task(monkeypatch):
    data = WindowedData(dataset_with_short_trials(), CFG.window)
    drawn = []
    real = meta_module.task_batch

    def spy(data, tasks, *args, **kwargs):
        drawn.extend(f"{t.subject}/{t.trial}" for t in tasks)
        return real(data, tasks, *args, **kwargs)

    monkeypatch.setattr(meta_module, "task_batch", spy)
    settings = MetaSettings(meta_epochs=3, meta_batch=4, n_support=N_SUPPORT, n_query=5, inner_steps=1,
                            bn_stat_windows=50, outer="algorithm1", support="contiguous")
    artifact = meta_train(context(data, settings))
    assert artifact.info["tasks_left_out"] == ["S01/T2", "S02/T2"]
    assert "30 windows" in artifact.info["tasks_left_out_because"]
    assert set(drawn) == {f"S0{s}/{t}" for s in (1, 2) for t in ("T0", "T1", "T3")}
    assert all(torch.isfinite(v).all() for v in artifact.params.values())


def test_a_random_support_keeps_every_trial_and_says_nothing():
    data = WindowedData(dataset_with_short_trials(), CFG.window)
    settings = MetaSettings(meta_epochs=1, meta_batch=8, n_support=N_SUPPORT, n_query=5, inner_steps=1,
                            bn_stat_windows=50, outer="algorithm1", support="random")
    assert "tasks_left_out" not in meta_train(context(data, settings)).info


def test_reptile_needs_only_the_support():
    data = WindowedData(dataset_with_short_trials(), CFG.window)
    settings = ReptileSettings(meta_epochs=1, meta_batch=4, n_support=30, inner_steps=1, bn_stat_windows=50,
                               support="contiguous")
    # 30 windows of support alone: T2 (25 windows) is left out, T3 (35) is a task.
    assert reptile_pretrain(context(data, settings)).info["tasks_left_out"] == ["S01/T2", "S02/T2"]


def test_no_trial_long_enough_is_one_error_naming_what_a_task_needs():
    data = WindowedData(dataset_with_short_trials(), CFG.window)
    settings = MetaSettings(meta_epochs=1, n_support=400, n_query=5, inner_steps=1, support="contiguous")
    with pytest.raises(DataError, match=r"no training trial is long enough .* at least 420 windows.* 281 windows"):
        meta_train(context(data, settings))


def test_a_run_on_recordings_with_short_trials_says_which_it_left_out(tmp_path, cli):
    from fewshotgait.data.recordings import write_recordings

    write_recordings(dataset_with_short_trials(), tmp_path / "rec")
    result = cli("run", "--suite", TINY, "--data", tmp_path / "rec", "--set", "run.methods=['maml']",
                 "--set", "run.folds=['S01']", "--set", "data.window=20", "--set", "maml.n_support=10",
                 "--set", "maml.n_query=5", "--set", "maml.support='contiguous'", "--set", "grid.calibration_seconds=[0.3]",
                 "--out", tmp_path / "run")
    assert result.exit_code == 0, result.output
    assert "1 training trial(s) too short to be a meta-training task" in result.output
    assert "S02/T2" in result.output
