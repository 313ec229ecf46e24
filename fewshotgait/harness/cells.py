"""The harness: folds x methods x repeats, each cell adapted and scored, records appended.

Data flows one way: dataset -> windows and tasks -> folds -> methods (pre-train once per fold and
pre-training key, adapt per calibration set) -> records. Every random draw comes from a seed
derived from the suite seed and the names of what it is for, so that

- calibration segments depend on (seed, subject, trial, repeat) only: every method sees the same;
- pre-training depends on (seed, held-out subject, pre-training key): DE, TL and SFT share it;
- adaptation depends on (seed, held-out subject, method, repeat): adding a method changes nothing
  else.
"""
from __future__ import annotations

import contextlib
import math
import time
from dataclasses import dataclass, field

import numpy as np

from fewshotgait import model
from fewshotgait.data.schema import Dataset
from fewshotgait.data.windows import Fold, Task, WindowedData, calibration_split, leave_one_subject_out
from fewshotgait.engine import device, precision
from fewshotgait.errors import ConfigError, FewShotGaitError, describe
from fewshotgait.harness import deployment
from fewshotgait.config.identity import artifact_identity, identity
from fewshotgait.config.tree import Config
from fewshotgait.config.upgrade import v1_artifact_key
from fewshotgait.results.divergence import Bounds, calibration_loss, divergence, finite
from fewshotgait.results.metrics import incline_rmse, point_metrics
from fewshotgait.results.records import Record, failed_record, point_record
from fewshotgait.results.run_folder import RunFolder, provenance
from fewshotgait.harness.seeds import data_fingerprint, derive_seed
from fewshotgait.training import (
    Calibration,
    FineTuning,
    PretrainContext,
    Pretrained,
    PredictorSet,
    adapt_sets,
)
from fewshotgait.model import Labels, ModelConfig
from fewshotgait.training import settings_for_pretraining
from fewshotgait.util.progress import Progress

ADAPT_BATCH = 8  # calibration sets adapted together (bounds the parameter copies held at once)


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


class MethodFailure(Exception):
    """A method (or its plugin) failed inside a cell: the cell is recorded as failed."""


def check_baseline(outputs_by_step: dict, steps: list[int]) -> None:
    """Non-finite predictions before any fine-tuning step are the method's fault: MethodFailure, and
    the cell is recorded as failed (only where they matter: step 0 is scored, or a later step is
    non-finite and so has nothing finite to be compared with)."""
    if finite(outputs_by_step[0]):
        return
    for step in steps:
        if step == 0 or not finite(outputs_by_step[step]):
            raise MethodFailure("non-finite predictions before any fine-tuning (step 0)"
                                + (f", so step {step} has nothing finite to be compared with" if step else ""))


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


class Harness:
    def __init__(self, config: Config, registry: dict, dataset: Dataset, folder: RunFolder,
                 progress: Progress | None = None):
        self.config = config
        self.registry = registry
        self.dataset = dataset
        self.folder = folder
        self.progress = progress or Progress(enabled=False)
        run = config.run
        self.window = config.data.window
        self.seed = run.seed
        self.precision = run.precision
        self.device = device.resolve(run.device)  # refuses cuda where there is none
        self.data = WindowedData(dataset, self.window, self.device)
        self.bounds = Bounds.of(run)
        self.model_config = ModelConfig.of(config.model, len(dataset.channels), self.window)
        self.weights = config.loss
        self.folds = leave_one_subject_out(dataset.subjects, run.held_out)
        self.fingerprint = data_fingerprint(dataset)
        self._pretrained: dict[str, Pretrained] = {}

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

    # ------------------------------------------------------------------------------- pre-training
    def pretrain_key(self, method, fold: Fold) -> tuple[str, int]:
        """(the artifact's name in the run folder, the pre-training seed) of `method` on `fold`."""
        seed = derive_seed(self.seed, fold.held_out, method.pretraining)
        key = artifact_identity(pretraining=method.pretraining, settings=self.pretraining_settings(method),
                                config=self.config, train=fold.train_subjects, data=self.fingerprint, seed=seed)
        return f"{method.pretraining}-{fold.held_out}-{key}", seed

    def pretraining_settings(self, method):
        """The method's settings as its pre-training reads them (a rule that follows [finetune] resolved)."""
        return settings_for_pretraining(self.config.settings_of(method), self.config.finetune)

    def cached_artifact(self, method, fold: Fold, migrate: bool = True) -> Pretrained | None:
        """The artifact the run folder holds for `method` on `fold`, or None. A folder written under
        schema 1 named it otherwise (config.upgrade.v1_artifact_key): found under that name, it is
        renamed to this schema's (`migrate`: by a command that holds the folder's lock) or read there."""
        key, seed = self.pretrain_key(method, fold)
        if self.folder.legacy_artifacts and not self.folder.artifact_path(key).is_file():
            settings = self.config.settings_of(method)
            old = v1_artifact_key(self.config.to_dict(), pretraining=method.pretraining,
                                  section=method.settings_section, settings_keys=set(settings.to_dict()),
                                  held_out=fold.held_out, train=fold.train_subjects, fingerprint=self.fingerprint,
                                  seed=seed)
            if not migrate:
                return self.folder.load_artifact(old)
            self.folder.rename_artifact(old, key)
        return self.folder.load_artifact(key)

    def compute_scope(self):
        """The context all of a run's computation executes in: run.device's settings (fewshotgait.engine.device)
        and run.precision's autocast on that device."""
        stack = contextlib.ExitStack()
        stack.enter_context(device.scope(self.device))
        stack.enter_context(precision.scope(self.precision, self.device))
        return stack

    def on_device(self, artifact: Pretrained) -> Pretrained:
        """The artifact with its tensors on run.device (one loaded from the run folder or shipped from a
        worker is on the CPU)."""
        return Pretrained(device.on_device(artifact.params, self.device), device.on_device(artifact.buffers, self.device),
                          artifact.info)

    def compute_pretrained(self, method, fold: Fold) -> Pretrained:
        """Pre-train `method` on the fold's training subjects (no cache; workers call this)."""
        seed = self.pretrain_key(method, fold)[1]
        tasks = self.data.tasks_of(fold.train_subjects)
        mean, std = self.data.channel_stats(tasks)
        buffers = {**model.init_buffers(self.model_config, device=self.device), "input_mean": mean, "input_std": std}
        context = PretrainContext(self.data, tasks, self.model_config, buffers,
                                  self.pretraining_settings(method), seed,
                                  self.progress.callback(f"{fold.held_out} {method.pretraining}"), self.weights,
                                  self.device)
        started = time.perf_counter()
        with self.compute_scope():
            artifact = method.pretrain(context)
        artifact.info["pretrain_seconds"] = time.perf_counter() - started
        return artifact

    def pretrained(self, method, fold: Fold) -> Pretrained:
        """The fold's pre-trained artifact: from memory, from the run folder, or computed and saved."""
        key = self.pretrain_key(method, fold)[0]
        if key in self._pretrained:
            return self._pretrained[key]
        artifact = self.cached_artifact(method, fold)
        if artifact is None:
            artifact = self.compute_pretrained(method, fold)
            self.folder.save_artifact(key, artifact)
            artifact.info["cached"] = False
        else:
            artifact = self.on_device(artifact)
            artifact.info["cached"] = True
        self._pretrained[key] = artifact
        return artifact

    # ---------------------------------------------------------------------------------- the cells
    def cell_id(self, fold: Fold, method_name: str, repeat: int) -> str:
        return f"{fold.held_out}/{method_name}/{repeat}"

    def lr_of(self, method_name: str, method=None) -> float:
        """The fine-tuning lr the configuration gives method `method_name` (0: it does not fine-tune)."""
        return self.config.lr_of(method_name)

    def finetuning(self, method_name: str, seed: int) -> FineTuning:
        """The fine-tuning protocol handed to the method: [finetune], its bn_stats, the [loss] weights, its
        settings section (as its pre-training read it)."""
        section = self.config.finetune
        method = self.registry[method_name].method if method_name in self.registry else None
        return FineTuning(step=section.step, batch_size=section.batch_size,
                          bn_stats=self.config.adaptation_of(method_name).bn_stats,
                          weights=self.weights, seed=seed,
                          settings=self.pretraining_settings(method) if method is not None else None)

    def todo(self) -> list[tuple[Fold, str, int]]:
        """(fold, method, repeat) of every cell not yet complete in the run folder."""
        done = self.folder.completed_cells()
        return [(f, m, r) for f in self.folds for m in self.config.run.methods
                for r in range(self.config.run.repeats) if self.cell_id(f, m, r) not in done]

    def method_of(self, name: str):
        entry = self.registry[name]
        if entry.method is None:
            raise MethodFailure(f"method {name!r} from {entry.package} is broken: {entry.error}")
        return entry.method

    def cell_records(self, fold: Fold, name: str, repeat: int, pretrained) -> list[Record]:
        """Records of one cell, or one 'failed' record carrying the error.

        `pretrained` is the artifact, or a MethodFailure when pre-training (or loading the
        method) already failed. Bad input (FewShotGaitError) and interrupts propagate.
        """
        try:
            if isinstance(pretrained, MethodFailure):
                raise pretrained
            method = self.method_of(name)
            records = self.evaluate_cell(method, name, pretrained, fold, repeat)
            return deployment.attach(self, records, method, name, pretrained, fold, repeat)  # once per cell
        except (FewShotGaitError, KeyboardInterrupt):
            raise
        except Exception as exc:  # a method's failure is recorded; the other cells go on
            error = str(exc) if isinstance(exc, MethodFailure) else f"adapt failed: {describe(exc)}"
            return [self.failed_record(fold, name, repeat, error)]

    def failed_record(self, fold: Fold, name: str, repeat: int, error: str) -> Record:
        return failed_record(subject=fold.held_out, method=name, protocol=self.config.run.protocol,
                             repeat=repeat, error=error)

    def pretrained_or_failure(self, name: str, fold: Fold, broken: dict):
        """The artifact, or a MethodFailure (remembered in `broken`, so it is not retried this run)."""
        try:
            method = self.method_of(name)
            key = self.pretrain_key(method, fold)[0]
            if key not in broken:
                return self.pretrained(method, fold)
            return broken[key]
        except MethodFailure as exc:
            return exc
        except (FewShotGaitError, KeyboardInterrupt):
            raise
        except Exception as exc:
            broken[key] = MethodFailure(f"pretrain failed: {describe(exc)}")
            return broken[key]

    def run_cells(self, executor=None) -> list[dict]:
        """Every cell not yet done; returns the failed cells (each also recorded as failed).

        The driver appends each cell's records as it completes, whichever executor computed it
        (fewshotgait.harness.executors: local, processes, ray), so resume and atomicity are the same.
        """
        todo = self.todo()
        total = len(self.folds) * len(self.config.run.methods) * self.config.run.repeats
        self.progress.start_cells(len(todo), total=total)
        if executor is None:
            broken: dict = {}
            finished = ((fold, name, repeat, self.cell_records(fold, name, repeat,
                                                               self.pretrained_or_failure(name, fold, broken)))
                        for fold, name, repeat in self._announce(todo))
        else:
            finished = executor.execute(self, todo)
        failures = []
        for fold, name, repeat, records in finished:
            cell = self.cell_id(fold, name, repeat)
            if records[0]["status"] == "failed":
                failures.append({"cell": cell, "error": records[0]["error"]})
                self.progress.log(f"cell {cell} failed: {records[0]['error']}")
            self.folder.append_cell(cell, records)
            self.progress.cell_done()
        return failures

    def _announce(self, todo):
        for fold, name, repeat in todo:
            self.progress.cell(f"{fold.held_out} {name} repeat {repeat}")
            yield fold, name, repeat

    def adaptation_groups(self, points: list[Point], protocol: str | None = None) -> list[list[Point]]:
        """The points adapted together, in order: ADAPT_BATCH trials at a time (protocol "task"), or
        per calibration length, shortest first, every trial of it pooled into one set ("subject")."""
        if (self.config.run.protocol if protocol is None else protocol) == "task":
            return [points[i:i + ADAPT_BATCH] for i in range(0, len(points), ADAPT_BATCH)]
        lengths = sorted({p.calibration_seconds for p in points})
        return [[p for p in points if p.calibration_seconds == s] for s in lengths]

    def adaptation_seeds(self, fold: Fold, name: str, repeat: int, group_index: int) -> tuple[int, int]:
        """(the seed the method's adapt gets, FineTuning.seed: the mini-batch order) of one adaptation
        group of a cell; export re-derives a run's adaptation with the same."""
        group_seed = derive_seed(derive_seed(self.seed, fold.held_out, name, repeat), group_index)
        return group_seed, derive_seed(group_seed, "minibatch")

    def evaluate_cell(self, method, name: str, pretrained: Pretrained, fold: Fold, repeat: int,
                      lr: float | None = None) -> list[Record]:
        """Records of one cell; `lr` (tune-lr's probe) replaces the configured learning rate."""
        steps = sorted(self.config.grid.steps)
        points, _ = self.points(fold, repeat)
        lr = self.lr_of(name, method) if lr is None else float(lr)
        protocol = self.config.run.protocol
        records = []
        for group_index, group in enumerate(self.adaptation_groups(points)):
            if protocol == "task":
                calibrations = [self.calibration(p.calibration) for p in group]
            else:
                calibrations = [self.calibration(np.concatenate([p.calibration for p in group]))]
            started = time.perf_counter()
            group_seed, order_seed = self.adaptation_seeds(fold, name, repeat, group_index)
            with self.compute_scope():
                trajectories = adapt_sets(method, pretrained, calibrations, max(steps), lr, group_seed,
                                          self.finetuning(name, order_seed))
            per_step = (time.perf_counter() - started) / len(calibrations) / max(1, max(steps))
            losses: dict[int, dict[int, float]] = {}  # per calibration set: step -> its calibration loss
            scored: dict[int, PredictorSet] = {}  # per calibration set: its trajectory at every scored step
            for index, point in enumerate(group):
                which = index if protocol == "task" else 0
                if which not in losses:
                    with self.compute_scope():
                        scored[which] = PredictorSet([trajectories[which][step] for step in sorted({0, *steps})])
                    losses[which] = self.calibration_losses(scored[which], calibrations[which], steps)
                for step, status, metrics, block in self.score_point(scored[which], point, steps,
                                                                          losses[which]):
                    confusion = metrics.pop("confusion") if metrics else None
                    records.append(point_record(
                        subject=fold.held_out, method=name, protocol=protocol,
                        calibration_seconds=point.calibration_seconds, steps=step, repeat=repeat,
                        task=point.task.trial, mode=point.task.mode, lr=lr, status=status,
                        calibration_windows=int(len(calibrations[which].x)), metrics=metrics, confusion=confusion,
                        timing={"pretrain_s": round(pretrained.info.get("pretrain_seconds", math.nan), 4),
                                "pretrain_cached": bool(pretrained.info.get("cached")),
                                "finetune_s_per_step": round(per_step, 6)},
                        divergence=block,
                    ))
        return records

    def calibration_losses(self, scored: PredictorSet, calibration: Calibration, steps: list[int]) -> dict[int, float]:
        """step -> the fine-tuning loss on the calibration set (0 included), for the loss-ratio bound;
        {} where that bound is off or nothing is fine-tuned. `scored`: the trajectory at steps
        sorted({0, *steps}), as score_point takes it."""
        if not (self.bounds.needs_loss and max(steps) > 0):
            return {}
        with self.compute_scope():
            outputs = scored(calibration.x)
        return {step: calibration_loss(o, calibration.y, self.weights) for step, o in zip(sorted({0, *steps}), outputs)}

    def score_point(self, scored: PredictorSet, point: Point, steps: list[int], losses: dict[int, float]):
        """(step, status, metrics or None, divergence block or None) of each step count of one point:
        every step count scored in one pass, with 0 steps for the divergence baseline (results.divergence).
        `scored`: the adaptation's trajectory at steps sorted({0, *steps}), folded once for all its points."""
        x = self.data.inputs(point.evaluation)
        y = Labels(*self.data.labels(point.evaluation))
        with self.compute_scope():
            by_step = dict(zip(sorted({0, *steps}), scored(x)))
        check_baseline(by_step, steps)
        baseline_rmse = incline_rmse(by_step[0], y) if finite(by_step[0]) else math.nan
        for step in steps:
            block = None if step == 0 else divergence(by_step[step], y, baseline_rmse, self.bounds,
                                                      losses.get(step), losses.get(0))
            if block is None:
                yield step, "ok", point_metrics(by_step[step], y), None
            else:
                yield step, "diverged", None, block

    def calibration(self, ends: np.ndarray) -> Calibration:
        return Calibration(self.data.inputs(ends), Labels(*self.data.labels(ends)))

    def calibration_at(self, fold: Fold, repeat: int, seconds: float, pooled: bool | None = None) -> Calibration:
        """The calibration set a subject is adapted on at `seconds`: the first trial's (protocol
        "task"), or every trial's pooled (protocol "subject", or `pooled`); the shortest grid length
        if `seconds` is not on the grid. The deployment measurement and `export` adapt on it."""
        points, _ = self.points(fold, repeat)
        lengths = sorted({p.calibration_seconds for p in points})
        chosen = [p for p in points if p.calibration_seconds == (seconds if seconds in lengths else lengths[0])]
        if not (self.config.run.protocol == "subject" if pooled is None else pooled):
            chosen = chosen[:1]
        return self.calibration(np.concatenate([p.calibration for p in chosen]))

    # ---------------------------------------------------------------------------------- manifest
    def manifest(self, plan: Plan) -> dict:
        methods = {n: {"package": self.registry[n].package, "version": self.registry[n].version,
                       "target": self.registry[n].target,
                       "bn_stats": self.config.adaptation_of(n).bn_stats,
                       # What of the fine-tuning protocol the method does not honour (Method.ignores).
                       **({"ignores": dict(self.registry[n].method.ignores)}
                          if getattr(self.registry[n].method, "ignores", None) else {})}
                   for n in self.config.run.methods}
        return {
            **provenance(),
            "config": self.config.to_dict(),
            "config_hash": identity(self.config, "run", data=self.fingerprint),
            "device": device.describe(self.device),
            "data": {"name": self.dataset.name, "fingerprint": self.fingerprint, "subjects": self.dataset.subjects,
                     "trials": len(self.dataset.trials), "frames": self.dataset.frames, "fs_hz": self.dataset.fs_hz,
                     "channels": list(self.dataset.channels)},
            "folds": [f.held_out for f in self.folds], "excluded": plan.excluded, "left_out": plan.left_out,
            "methods": methods,
        }
