"""Windows, tasks and folds: from trials to model inputs without copying the recording k times.

A model input at frame t is the previous k frames (t-k+1 .. t) of every channel; its labels are
those of frame t. All trials are concatenated into one (frames, channels) tensor and
`Tensor.unfold` gives a (frames-k+1, channels, k) view of every window; a batch is then an index
into that view (only the batch is copied). A window is identified by its end frame in the
concatenated recording, and only end frames whose k frames lie inside one trial are ever used.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from fewshotgait.data.schema import Dataset
from fewshotgait.errors import DataError


@dataclass(frozen=True)
class Task:
    """One trial of one subject: a meta-learning task and a unit of evaluation."""

    index: int  # position in Dataset.trials
    subject: str
    trial: str
    mode: str
    start: int  # first frame in the concatenated recording
    stop: int  # one past the last frame

    @property
    def frames(self) -> int:
        return self.stop - self.start

    def window_ends(self, window: int) -> np.ndarray:
        """Every end frame whose window lies inside this trial."""
        return np.arange(self.start + window - 1, self.stop, dtype=np.int64)


@dataclass(frozen=True)
class Fold:
    held_out: str
    train_subjects: tuple[str, ...]
    # The name a pre-training's seed and artifact take instead of held_out: two inner folds that train on
    # the same subjects share one pre-training under it (tune.inner_folds = "paired"); "" for every other fold.
    pretrain_as: str = ""


class WindowedData:
    """All trials of a dataset as one tensor, for gathering windows by their end frame, on `device`
    (run.device): every window, label and statistic taken from it is on that device."""

    def __init__(self, dataset: Dataset, window: int, device: torch.device | str = "cpu"):
        if window < 1:
            raise DataError(f"window must be at least 1 frame, got {window}")
        short = [t for t in dataset.trials if t.frames < window]
        if short:
            raise DataError(f"{short[0].source}: trial {short[0].subject}/{short[0].trial} has {short[0].frames}"
                            f" frames, shorter than one window ({window} frames)")
        self.dataset = dataset
        self.window = window
        self.device = torch.device(device)

        def column(arrays, dtype) -> torch.Tensor:
            return torch.from_numpy(np.concatenate(arrays).astype(dtype)).to(self.device)

        self.signals = column([t.signals for t in dataset.trials], np.float32)
        self.mode = column([t.mode for t in dataset.trials], np.int64)
        self.phase = column([t.phase for t in dataset.trials], np.int64)
        self.incline = column([t.incline_deg for t in dataset.trials], np.float32)
        bounds = np.cumsum([0] + [t.frames for t in dataset.trials])
        self.tasks = [Task(i, t.subject, t.trial, t.main_mode, int(bounds[i]), int(bounds[i + 1]))
                      for i, t in enumerate(dataset.trials)]
        # (frames - k + 1, channels, k): a view, no copy.
        self._windows = self.signals.unfold(0, window, 1)

    def tasks_of(self, subjects) -> list[Task]:
        wanted = set(subjects)
        return [t for t in self.tasks if t.subject in wanted]

    def inputs(self, ends) -> torch.Tensor:
        """(N, channels, k) model inputs for the windows ending at `ends`."""
        ends = torch.as_tensor(ends, dtype=torch.int64, device=self.device)
        return self._windows[ends - (self.window - 1)]

    def labels(self, ends) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(mode, phase, incline) labels of the windows ending at `ends` (their last frame)."""
        ends = torch.as_tensor(ends, dtype=torch.int64, device=self.device)
        return self.mode[ends], self.phase[ends], self.incline[ends]

    def channel_stats(self, tasks: list[Task]) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-channel mean and std over the frames of `tasks` (input normalisation)."""
        frames = torch.cat([self.signals[t.start:t.stop] for t in tasks]).double()
        std = frames.std(dim=0, unbiased=False).clamp_min(1e-8)
        return frames.mean(dim=0).float(), std.float()


def leave_one_subject_out(subjects: list[str], held_out: list[str] | None = None) -> list[Fold]:
    """One fold per held-out subject (all of them, or the listed subset), training on the rest."""
    chosen = subjects if held_out is None else held_out
    unknown = [s for s in chosen if s not in subjects]
    if unknown:
        raise DataError(f"unknown subject {unknown[0]!r} for a fold (subjects: {', '.join(subjects)})")
    if len(subjects) < 2:
        raise DataError(f"leave-one-subject-out needs at least 2 subjects, the data has {len(subjects)}")
    return [Fold(s, tuple(o for o in subjects if o != s)) for s in chosen]


def sample_support_query(task: Task, window: int, n_support: int, n_query: int,
                         rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Meta-training sets of one task: n + m distinct windows drawn at random, split n / m.

    As in the paper's Algorithm 1 the two sets are disjoint as windows; they may share frames,
    which is harmless inside training (frame-disjointness matters between calibration and
    evaluation, see calibration_split).
    """
    ends = task.window_ends(window)
    replace = len(ends) < n_support + n_query
    chosen = rng.choice(ends, size=n_support + n_query, replace=replace)
    return chosen[:n_support], chosen[n_support:]


def contiguous_support_query(task: Task, window: int, n_support: int, n_query: int,
                             rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Meta-training sets of one task as deployment sees them (maml.support = "contiguous"): the support
    is one segment of n_support consecutive windows at a random place in the trial, and the query
    n_query windows drawn at random (with replacement only if too few) from the windows that share no
    frame with it, as calibration_split leaves them for evaluation."""
    places = contiguous_support_places(task, window, n_support)
    if not len(places):
        raise DataError(f"trial {task.subject}/{task.trial}: {len(task.window_ends(window))} windows, too few for a"
                        f" contiguous support of {n_support} windows and a query (at least {n_support + window})")
    # Drawn among the places that leave a query; on a trial where every place does (n_support + 2 x window
    # windows or more: every simulated trial) this is the draw over every place, as before.
    first = int(places[rng.integers(0, len(places))])
    support, rest = calibration_split(task, window, n_support, first)
    query = rng.choice(rest, size=n_query, replace=len(rest) < n_query)
    return support, query


def contiguous_support_places(task: Task, window: int, n_support: int) -> np.ndarray:
    """The first end frames of a contiguous support of `n_support` windows that leave at least one window
    sharing no frame with it (a query, as calibration_split leaves evaluation windows): one ending before
    the support's first frame, or starting after its last. Empty on a trial of fewer than
    n_support + window windows; every place on one of n_support + 2 x window or more."""
    ends = task.window_ends(window)
    firsts = ends[:max(0, len(ends) - n_support + 1)]
    before = firsts >= task.start + 2 * window - 1  # the trial's first window ends before the support's first frame
    after = firsts <= task.stop - window - n_support  # its last window starts after the support's last frame
    return firsts[before | after]


def calibration_split(task: Task, window: int, calibration_frames: int, first_label: int,
                      min_evaluation_frames: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Calibration and evaluation window ends of one trial, sharing no frame.

    Calibration labels cover `calibration_frames` consecutive frames starting at end frame
    `first_label`; each calibration window reaches k-1 frames further back, so the calibration
    recording spans [first_label-k+1, first_label+calibration_frames-1]. Evaluation windows are
    all windows of the trial that do not touch that span (before it or after it).
    """
    lo = first_label - (window - 1)
    hi = first_label + calibration_frames - 1  # last calibration frame (inclusive)
    if lo < task.start or hi >= task.stop:
        raise DataError(f"trial {task.subject}/{task.trial}: calibration span [{lo}, {hi}] outside the trial")
    calibration = np.arange(first_label, hi + 1, dtype=np.int64)
    ends = task.window_ends(window)
    evaluation = ends[(ends < lo) | (ends - (window - 1) > hi)]
    if len(evaluation) < min_evaluation_frames:
        raise DataError(f"trial {task.subject}/{task.trial}: {len(evaluation)} evaluation windows left after"
                        f" {calibration_frames} calibration frames")
    return calibration, evaluation
