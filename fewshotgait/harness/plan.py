"""Planning a run: each fold's points (a trial's calibration and evaluation windows at one calibration
length and repeat), and which subjects can serve each length, checked before any work starts.

Calibration segments depend on (seed, subject, trial, repeat) only: every method sees the same.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fewshotgait.data.windows import Fold, Task, calibration_split
from fewshotgait.errors import ConfigError
from fewshotgait.harness.seeds import derive_seed


@dataclass
class Point:
    """One trial's calibration and evaluation windows at one calibration length and repeat."""

    task: Task
    calibration_seconds: float
    calibration: np.ndarray
    evaluation: np.ndarray

@dataclass
class Plan:
    folds: list[Fold]
    excluded: list[dict] = field(default_factory=list)  # trials too short for a calibration length
    # Subjects none of whose trials serves a calibration length: left out of that grid point only.
    left_out: list[dict] = field(default_factory=list)

# Leave-one-subject-out needs this many held-out subjects at every grid point (or every fold, in
# a run of fewer folds): one subject is no interval across subjects.
MIN_SUBJECTS_PER_POINT = 2

def first_label(task: Task, window: int, calibration_frames: int, min_eval_frames: int, u: float,
                mode: str) -> int | None:
    """Where a calibration segment starts; None when the trial cannot serve this length.

    The segment is placed so that at least `min_eval_frames` evaluation windows follow it.
    """
    lo = task.start + window - 1
    hi = task.stop - calibration_frames - window + 1 - min_eval_frames
    if hi < lo:
        return None
    return lo if mode == "start" else lo + int(u * (hi - lo + 1))

def labelled_frames(seconds: float, fs_hz: float, window: int, reading: str = "reach_back") -> int:
    """Calibration windows (one per labelled end frame) that `seconds` of calibration give under
    run.calibration_windows: every frame of the segment ("reach_back", whose first window reaches
    window-1 frames before it), or only the windows wholly inside it ("inside": window-1 fewer, and
    the segment is all the signal they use). A length too short for "inside" is refused."""
    frames = round(seconds * fs_hz)
    if reading == "reach_back":
        return frames
    if frames < window:
        raise ConfigError(f"grid.calibration_seconds: {seconds:g} s is {frames} frames, shorter than one window"
                          f" ({window} frames), so run.calibration_windows = 'inside' leaves no calibration window;"
                          " drop that length or use 'reach_back'")
    return frames - (window - 1)

def evaluation_frames(min_evaluation_seconds: float, fs_hz: float) -> int:
    """run.min_evaluation_seconds in frames (at least one evaluation window)."""
    return max(1, round(min_evaluation_seconds * fs_hz))


class Planning:
    """The points of a fold and the plan of a run (a part of harness.cells.Harness)."""

    # ---------------------------------------------------------------------------------- planning
    def points(self, fold: Fold, repeat: int) -> tuple[list[Point], list[dict]]:
        run, fs = self.config.run, self.dataset.fs_hz
        min_eval = evaluation_frames(run.min_evaluation_seconds, fs)
        points, excluded = [], []
        for task in self.data.tasks_of([fold.held_out]):
            u = np.random.default_rng(derive_seed(self.seed, "calibration", task.subject, task.trial, repeat)).random()
            for seconds in sorted(self.config.grid.calibration_seconds):
                # With "inside", a segment of `seconds` is the span of its frames - (k-1) labelled windows.
                frames = labelled_frames(seconds, fs, self.window, run.calibration_windows)
                start = first_label(task, self.window, frames, min_eval, u, run.calibration_offset)
                if start is None:
                    excluded.append({"subject": task.subject, "trial": task.trial, "calibration_seconds": seconds,
                                     "frames": task.frames})
                    continue
                calibration, evaluation = calibration_split(task, self.window, frames, start, min_eval)
                points.append(Point(task, seconds, calibration, evaluation[::run.eval_stride]))
        return points, excluded

    def plan(self) -> Plan:
        """Check what every fold can evaluate before any work starts.

        A subject whose trials are all too short for a calibration length (plus
        run.min_evaluation_seconds) is left out of that grid point only; the run is refused where a
        point would keep fewer than MIN_SUBJECTS_PER_POINT subjects (every fold, with fewer folds).
        A subject left out of every point has no cell: its fold is dropped from the run.
        """
        lengths = sorted(self.config.grid.calibration_seconds)
        plan = Plan(list(self.folds))
        serving: dict[float, list[str]] = {seconds: [] for seconds in lengths}
        for fold in self.folds:
            points, excluded = self.points(fold, 0)  # whether a trial serves a length is the same for every repeat
            plan.excluded.extend(excluded)
            served = {p.calibration_seconds for p in points}
            for seconds in lengths:
                if seconds in served:
                    serving[seconds].append(fold.held_out)
                else:
                    plan.left_out.append({"subject": fold.held_out, "calibration_seconds": seconds})
        needed = min(MIN_SUBJECTS_PER_POINT, len(self.folds))
        for seconds in lengths:
            if len(serving[seconds]) < needed:
                which = f"subject {serving[seconds][0]} only" if serving[seconds] else "no subject"
                raise ConfigError(f"grid.calibration_seconds: no trial is long enough for {seconds} s of calibration"
                                  f" plus {self.config.run.min_evaluation_seconds} s of evaluation"
                                  f" (window {self.window} frames) in {needed} subject{'s' if needed > 1 else ''}"
                                  f" ({which}); drop that length or lower run.min_evaluation_seconds")
        plan.folds = [f for f in self.folds if any(f.held_out in serving[s] for s in lengths)]
        self.folds = plan.folds
        return plan
