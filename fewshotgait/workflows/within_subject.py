"""The within-subject reference: how learnable one subject's own gait data are, with plenty of it.

For each subject, a model is trained with the package's supervised procedure
(training.supervised_pretrain, at the smaller budget WITHIN_SUBJECT_SETTINGS) on that subject's own
training trials, and scored on the subject's remaining trials, per locomotion mode. No compared
method owns it: it is a property of the data (the ceiling a subject's own data set), used to see
how regular simulated strides are (issue 25; docs/SIMULATOR.md, "The within-subject reference").

The split (split_trials), per subject and condition (mode, incline, speed: the trial id without its
repetition number):
- a condition with two or more trials: its last repetition is scored, the others train;
- a condition with one trial (e.g. the quick suite's treadmill trials): the trial is cut in time, the
  first TRAIN_SHARE of its frames train, the rest is scored (a window lies wholly on one side of the
  cut, so no scored window shares a frame with a training window).
So every condition is both trained on and scored, and the two sets are frame-disjoint.

It lives in workflows because it trains (data must not import training).
"""
from __future__ import annotations

import re
import time
from collections import defaultdict

import numpy as np
import torch

from fewshotgait import model
from fewshotgait.data.schema import MODES, Dataset
from fewshotgait.data.windows import Task, WindowedData
from fewshotgait.errors import ConfigError
from fewshotgait.results.metrics import point_metrics
from fewshotgait.training import PretrainContext
from fewshotgait.model import Labels, LossWeights, ModelConfig
from fewshotgait.training import SupervisedSettings, supervised_pretrain

#: The supervised procedure's settings for the reference: SupervisedSettings with a smaller budget,
#: so one subject trains in seconds to a minute on one CPU core (the quick suite's supervised budget,
#: 8 epochs instead of 5 because a single subject has less variety to learn than eight).
WITHIN_SUBJECT_SETTINGS = SupervisedSettings(max_epochs=8, samples_per_epoch=8000, validation_windows=2000,
                                             bn_stat_windows=4000)
#: Share of a lone trial's frames that train (the time-cut fallback of split_trials).
TRAIN_SHARE = 0.7
#: Every EVAL_STRIDE-th scored window is evaluated (the suites' run.eval_stride).
EVAL_STRIDE = 5
METRICS = ("phase_accuracy", "mode_accuracy", "incline_rmse")  # the reference scores the paper's three

_REPEAT = re.compile(r"^(?P<condition>.+)_(?P<repeat>\d+)$")


def _condition(trial_id: str) -> tuple[str, int]:
    """('LW_0deg_0.9mps', 2) from 'LW_0deg_0.9mps_2'; a trial id without a repetition number is its
    own condition, repetition 1."""
    m = _REPEAT.match(trial_id)
    return (m["condition"], int(m["repeat"])) if m else (trial_id, 1)


def split_trials(tasks: list[Task], window: int) -> tuple[list[Task], list[Task]]:
    """(training tasks, scored tasks) of one subject (module docstring). Time-cut trials become two
    Tasks over parts of the trial's frames."""
    groups: dict[str, list[tuple[int, Task]]] = defaultdict(list)
    for task in tasks:
        condition, repeat = _condition(task.trial)
        groups[condition].append((repeat, task))
    train, score = [], []
    for condition in sorted(groups):
        members = [t for _, t in sorted(groups[condition], key=lambda rt: rt[0])]
        if len(members) > 1:
            train.extend(members[:-1])
            score.append(members[-1])
            continue
        task = members[0]
        cut = task.start + int(task.frames * TRAIN_SHARE)
        if cut - task.start < window or task.stop - cut < window:
            raise ConfigError(f"within-subject reference: trial {task.subject}/{task.trial} ({task.frames} frames) is"
                              f" too short to cut into training and scored parts of at least {window} frames")
        train.append(Task(task.index, task.subject, task.trial, task.mode, task.start, cut))
        score.append(Task(task.index, task.subject, task.trial, task.mode, cut, task.stop))
    return train, score


def _scored_ends(tasks: list[Task], window: int) -> dict[str, np.ndarray]:
    """Scored window ends per mode, every EVAL_STRIDE-th."""
    out: dict[str, list[np.ndarray]] = defaultdict(list)
    for task in tasks:
        out[task.mode].append(task.window_ends(window)[::EVAL_STRIDE])
    return {mode: np.concatenate(v) for mode, v in out.items()}


def _constant_metrics(data: WindowedData, train_ends: np.ndarray, ends: np.ndarray) -> dict:
    """A constant predictor fit on the training windows: the commonest phase and mode, the mean incline."""
    mode, phase, incline = (x.cpu().numpy() for x in data.labels(train_ends))
    y_mode, y_phase, y_incline = (x.cpu().numpy() for x in data.labels(ends))
    return {"phase_accuracy": float(np.mean(y_phase == np.bincount(phase).argmax())),
            "mode_accuracy": float(np.mean(y_mode == np.bincount(mode).argmax())),
            "incline_rmse": float(np.sqrt(np.mean((y_incline - incline.mean()) ** 2)))}


def within_subject_reference(dataset: Dataset, window: int = 100, subjects=None, seed: int = 0,
                             settings: dict | None = None, model_config: dict | None = None,
                             weights: LossWeights = LossWeights(), progress=None) -> dict:
    """Per subject and mode: the within-subject model's gait-phase accuracy, mode accuracy and
    incline RMSE on the subject's scored trials, next to a constant predictor's; plus their mean
    over subjects per mode. Deterministic under `seed` (CPU)."""
    data = WindowedData(dataset, window)
    chosen = list(dataset.subjects) if subjects is None else list(subjects)
    unknown = [s for s in chosen if s not in dataset.subjects]
    if unknown:
        raise ConfigError(f"within-subject reference: unknown subject {unknown[0]!r}"
                          f" (subjects: {', '.join(dataset.subjects)})")
    settings = WITHIN_SUBJECT_SETTINGS.replace(**(settings or {}))
    cfg = ModelConfig(channels=len(dataset.channels), window=window, **(model_config or {}))
    per_subject, seconds = {}, {}
    for i, subject in enumerate(chosen):
        started = time.perf_counter()
        train, score = split_trials(data.tasks_of([subject]), window)
        mean, std = data.channel_stats(train)
        buffers = {**model.init_buffers(cfg), "input_mean": mean, "input_std": std}
        torch.manual_seed(seed + i)
        ctx = PretrainContext(data, train, cfg, buffers, settings, seed + i, weights=weights)
        artifact = supervised_pretrain(ctx)
        train_ends = np.concatenate([t.window_ends(window) for t in train])
        rows = {}
        with torch.no_grad():
            for mode, ends in sorted(_scored_ends(score, window).items(), key=lambda kv: MODES.index(kv[0])):
                x, y = data.inputs(ends), Labels(*data.labels(ends))
                m = point_metrics(model.forward(artifact.params, artifact.buffers, x, "running"), y)
                rows[mode] = {**{k: m[k] for k in METRICS}, "n": m["n"],
                              "constant": _constant_metrics(data, train_ends, ends)}
        per_subject[subject] = rows
        seconds[subject] = time.perf_counter() - started
        if progress is not None:
            progress(i + 1, len(chosen), subject, seconds[subject])
    modes = [m for m in MODES if any(m in rows for rows in per_subject.values())]
    mean_by_mode = {m: {k: float(np.mean([r[m][k] for r in per_subject.values() if m in r])) for k in METRICS}
                    for m in modes}
    constant_by_mode = {m: {k: float(np.mean([r[m]["constant"][k] for r in per_subject.values() if m in r]))
                            for k in METRICS} for m in modes}
    return {"subjects": chosen, "window": window, "seed": seed, "eval_stride": EVAL_STRIDE,
            "train_share_of_lone_trials": TRAIN_SHARE,
            "settings": {k: getattr(settings, k) for k in ("max_epochs", "samples_per_epoch", "batch_size", "lr")},
            "by_mode": mean_by_mode, "constant_by_mode": constant_by_mode,
            "average": {k: float(np.mean([mean_by_mode[m][k] for m in modes])) for k in METRICS},
            "by_subject": per_subject, "seconds_by_subject": seconds}
