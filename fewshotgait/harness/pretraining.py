"""Pre-training in a run: each method's artifact per fold, keyed by what its pre-training reads
(config.identity.artifact_identity), computed once, saved in the run folder and reused.

Pre-training depends on (seed, held-out subject, pre-training key): DE, TL and SFT share it.
"""
from __future__ import annotations

import contextlib
import time

from fewshotgait import model
from fewshotgait.config.identity import artifact_identity
from fewshotgait.config.upgrade import v1_artifact_key
from fewshotgait.data.windows import Fold
from fewshotgait.engine import device, precision
from fewshotgait.harness.seeds import derive_seed
from fewshotgait.training import PretrainContext, Pretrained, settings_for_pretraining


class Pretraining:
    """A fold's pre-trained artifact: computed, saved and cached (a part of harness.cells.Harness)."""

    # ------------------------------------------------------------------------------- pre-training
    def pretrain_key(self, method, fold: Fold) -> tuple[str, int]:
        """(the artifact's name in the run folder, the pre-training seed) of `method` on `fold`."""
        name = fold.pretrain_as or fold.held_out  # paired inner folds share one pre-training
        seed = derive_seed(self.seed, name, method.pretraining)
        key = artifact_identity(pretraining=method.pretraining, settings=self.pretraining_settings(method),
                                config=self.config, train=fold.train_subjects, data=self.fingerprint, seed=seed)
        return f"{method.pretraining}-{name}-{key}", seed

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

    def note_left_out_tasks(self, key: str, artifact: Pretrained) -> None:
        """One line when meta-training left trials out of its tasks (training.batches.meta_training_tasks)."""
        left_out = artifact.info.get("tasks_left_out")
        if left_out:
            shown = ", ".join(left_out[:4]) + (f" and {len(left_out) - 4} more" if len(left_out) > 4 else "")
            self.progress.log(f"note: {key}: {len(left_out)} training trial(s) too short to be a meta-training task"
                              f" ({artifact.info.get('tasks_left_out_because')}) left out of its tasks: {shown}"
                              " (all in the artifact's info)")

    def compute_scope(self):
        """The context all of a run's computation executes in: run.threads, run.device's settings
        (fewshotgait.engine.device) and run.precision's autocast on that device."""
        stack = contextlib.ExitStack()
        stack.enter_context(device.threads(self.config.run.threads))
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
            self.note_left_out_tasks(key, artifact)
        else:
            artifact = self.on_device(artifact)
            artifact.info["cached"] = True
        self._pretrained[key] = artifact
        return artifact
