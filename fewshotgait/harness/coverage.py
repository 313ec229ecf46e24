"""`fewshotgait data validate`: which subjects and trials of a recordings directory can serve each
calibration length, by the rule a run plans with (Harness.points), so that short trials are
visible before a run."""
from __future__ import annotations

from fewshotgait.data.schema import Dataset
from fewshotgait.data.windows import Task
from fewshotgait.harness.plan import MIN_SUBJECTS_PER_POINT, evaluation_frames, first_label, labelled_frames

DEFAULT_CHECK_SECONDS = (1.0, 2.0, 3.0, 4.0, 5.0)  # without --suite: 1-5 s, window 100, 1 s of evaluation
DEFAULT_WINDOW = 100


def calibration_coverage(dataset: Dataset, window: int, lengths, min_evaluation_seconds: float,
                         reading: str = "reach_back") -> list[dict]:
    """Per calibration length: the subjects and trials that can serve it (the rule of Harness.points)."""
    min_eval = evaluation_frames(min_evaluation_seconds, dataset.fs_hz)
    tasks = [Task(i, t.subject, t.trial, t.main_mode, 0, t.frames) for i, t in enumerate(dataset.trials)]
    out = []
    for seconds in sorted(lengths):
        frames = labelled_frames(seconds, dataset.fs_hz, window, reading)
        fit = [t for t in tasks if first_label(t, window, frames, min_eval, 0.0, "start") is not None]
        subjects = sorted({t.subject for t in fit})
        out.append({"calibration_seconds": seconds, "subjects": len(subjects), "trials": len(fit),
                    "subjects_left_out": [s for s in dataset.subjects if s not in subjects]})
    return out


def check_recordings(directory: str, window: int | None = None, suite: str | None = None) -> dict:
    """A recordings directory checked against the data contract (load_data refuses a broken one)
    and summarised: datasets.summarize, the window, run.min_evaluation_seconds and the calibration
    coverage, at the --suite's calibration lengths, window and evaluation seconds if given."""
    from fewshotgait.data.datasets import load_data, summarize

    lengths, min_eval, reading = DEFAULT_CHECK_SECONDS, 1.0, "reach_back"
    if suite is not None:
        from fewshotgait.config import resolve_run
        from fewshotgait.harness.registry import discover

        config = resolve_run(suite, [], None, None, discover())
        lengths, min_eval = config.grid.calibration_seconds, config.run.min_evaluation_seconds
        reading = config.run.calibration_windows
        window = window or config.data.window
    window = window or DEFAULT_WINDOW
    dataset = load_data(directory, window=window)
    return {**summarize(dataset), "window": window, "min_evaluation_seconds": min_eval,
            "calibration": calibration_coverage(dataset, window, lengths, min_eval, reading)}


def coverage_warnings(summary: dict, directory: str) -> list[str]:
    """What a run would refuse or narrow, given check_recordings' summary: one line each."""
    out = []
    if summary["subjects"] < MIN_SUBJECTS_PER_POINT:
        out.append(f"{directory} holds a single subject; leave-one-subject-out needs at least"
                   f" {MIN_SUBJECTS_PER_POINT}")
    for row in summary["calibration"]:
        if summary["subjects"] >= MIN_SUBJECTS_PER_POINT and row["subjects"] < MIN_SUBJECTS_PER_POINT:
            out.append(f"{row['calibration_seconds']:g} s of calibration fits {row['subjects']}"
                       f" subject(s); a run refuses a grid point with fewer than {MIN_SUBJECTS_PER_POINT}")
    return out
