"""Where a suite's cells are computed: in-process (the default), a local process pool, or Ray.

The driver keeps every responsibility that makes results trustworthy: it decides which cells
are left, saves pre-training artifacts, and appends records as cells complete. Workers only
compute: a pre-training job returns an artifact, and a cell job returns its records. Each
pre-training artifact is computed once, on one worker, and then shipped to every cell that
needs it (pickled to a pool worker, or put in Ray's object store), never recomputed per cell.
Workers rebuild the dataset's windows once per process and cache them, and they apply the
driver's torch thread count, so the records are identical whatever the executor.

A job that fails on a worker is retried up to `retries` times: a worker that dies, or an
exception outside the method's own code. Then its cells are recorded as failed, and the run
never hangs. A method's own exceptions are already failed records, so they are not retried.
"""
from __future__ import annotations

import concurrent.futures as futures
import multiprocessing
import os
from dataclasses import dataclass

import torch

from .errors import ConfigError, describe
from .harness import Harness, MethodFailure

EXECUTORS = ("local", "processes", "ray")

# Per worker process: the harness rebuilt from the shipped config and dataset (one per run),
# and, in a pool worker, the job its initializer received.
_WORKER: dict = {}
_POOL: dict = {}


@dataclass(frozen=True)
class Job:
    """What a worker needs to rebuild the harness: shipped once per worker, not per cell."""

    key: str  # the run's config hash
    config: dict
    dataset: object
    threads: int


def _worker_harness(job: Job) -> Harness:
    if _WORKER.get("key") != job.key:
        from .progress import Progress
        from .registry import discover
        from .results import RunFolder

        torch.set_num_threads(job.threads)
        _WORKER.clear()
        _WORKER["key"] = job.key
        # The folder is never written by a worker: artifacts and records go back to the driver.
        _WORKER["harness"] = Harness(job.config, discover(), job.dataset, RunFolder(os.devnull),
                                     Progress(enabled=False))
    return _WORKER["harness"]


def pretrain_job(job: Job, name: str, held_out: str):
    harness = _worker_harness(job)
    fold = next(f for f in harness.folds if f.held_out == held_out)
    try:
        return harness.compute_pretrained(harness.method_of(name), fold)
    except MethodFailure as exc:
        return exc
    except Exception as exc:  # the method's own failure: its cells are recorded as failed
        return MethodFailure(f"pretrain failed: {describe(exc)}")


def cell_job(job: Job, name: str, held_out: str, repeat: int, pretrained) -> list[dict]:
    harness = _worker_harness(job)
    fold = next(f for f in harness.folds if f.held_out == held_out)
    return harness.cell_records(fold, name, repeat, pretrained)


def _pool_init(job: Job) -> None:
    _POOL["job"] = job


def _pool_pretrain(name: str, held_out: str):
    return pretrain_job(_POOL["job"], name, held_out)


def _pool_cell(name: str, held_out: str, repeat: int, pretrained):
    return cell_job(_POOL["job"], name, held_out, repeat, pretrained)


class _Driver:
    """The part common to pools: schedule pre-training, then cells, with bounded retries."""

    retries = 2

    def __init__(self, workers: int):
        if workers < 1:
            raise ConfigError(f"--workers must be at least 1, got {workers}")
        self.workers = workers

    def job(self, harness: Harness) -> Job:
        from .results import stable_hash

        return Job(stable_hash({"config": harness.config, "data": harness.fingerprint}), harness.config,
                   harness.dataset, torch.get_num_threads())

    def execute(self, harness: Harness, todo):
        """Yield (fold, name, repeat, records) as cells complete."""
        folds = {f.held_out: f for f in harness.folds}
        # Pre-training: one job per artifact that the run folder does not hold yet.
        needed: dict[str, tuple[str, str]] = {}
        artifacts: dict[str, object] = {}
        for fold, name, _ in todo:
            try:
                key = harness.pretrain_key(harness.method_of(name), fold)[0]
            except MethodFailure as exc:
                artifacts[f"broken:{name}"] = exc
                continue
            if key not in artifacts and key not in needed:
                cached = harness.folder.load_artifact(key)
                if cached is not None:
                    cached.info["cached"] = True
                    artifacts[key] = cached
                else:
                    needed[key] = (name, fold.held_out)
        self.start(harness)
        try:
            for (key, _), result in self.map("pretrain", list(needed.items()), lambda item: item[1]):
                if not isinstance(result, Exception):
                    harness.folder.save_artifact(key, result)
                    result.info["cached"] = False
                else:
                    result = result if isinstance(result, MethodFailure) else MethodFailure(
                        f"pretrain failed on a worker: {describe(result)}")
                artifacts[key] = result
                harness.progress.log(f"pre-trained {key}")

            def cell_args(item):
                fold, name, repeat = item
                try:
                    key = harness.pretrain_key(harness.method_of(name), fold)[0]
                except MethodFailure:
                    key = f"broken:{name}"
                return name, fold.held_out, repeat, self.ship(key, artifacts[key])

            for (fold, name, repeat), result in self.map("cell", todo, cell_args):
                if isinstance(result, Exception):  # infrastructure, after the retries
                    result = [harness.failed_record(fold, name, repeat, f"worker failed: {describe(result)}")]
                harness.progress.cell(f"{fold.held_out} {name} repeat {repeat} (done on a worker)")
                yield folds[fold.held_out], name, repeat, result
        finally:
            self.stop()

    def ship(self, key, artifact):
        return artifact


class ProcessExecutor(_Driver):
    """A local process pool (spawned processes: forking a process that holds torch threads can hang)."""

    def start(self, harness: Harness) -> None:
        self._job = self.job(harness)
        self._pool = self._new_pool()

    def _new_pool(self):
        return futures.ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("spawn"),
                                           initializer=_pool_init, initargs=(self._job,))

    def stop(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)

    def map(self, kind: str, items: list, args_of):
        """Yield (item, result) as jobs complete.

        When a worker dies the pool breaks and every job in flight fails with it. Those jobs
        then run one at a time, so that only the one that kills its worker is charged a retry.
        """
        function = _pool_pretrain if kind == "pretrain" else _pool_cell
        attempts = [0] * len(items)
        pending, suspects = list(range(len(items))), []
        while pending or suspects:
            batch = [suspects.pop(0)] if suspects else pending
            alone = batch is not pending
            submitted = {self._pool.submit(function, *args_of(items[i])): i for i in batch}
            if not alone:
                pending = []
            broken = False
            for future in futures.as_completed(submitted):
                i = submitted[future]
                try:
                    result = future.result()
                except futures.process.BrokenProcessPool as exc:
                    broken = True
                    if not alone:
                        suspects.append(i)
                        continue
                    attempts[i] += 1
                    if attempts[i] <= self.retries:
                        suspects.insert(0, i)
                        continue
                    result = exc
                except Exception as exc:  # pickling or other infrastructure trouble
                    attempts[i] += 1
                    if attempts[i] <= self.retries:
                        pending.append(i)
                        continue
                    result = exc
                yield items[i], result
            if broken:  # the pool is unusable once a worker died: start a fresh one
                self._pool.shutdown(wait=False, cancel_futures=True)
                self._pool = self._new_pool()


class RayExecutor(_Driver):
    """Ray tasks; `address` None starts a local Ray instance, "auto" joins an existing cluster."""

    def __init__(self, workers: int, address: str | None = None):
        super().__init__(workers)
        self.address = address

    def start(self, harness: Harness) -> None:
        try:
            import ray
        except ImportError:
            raise ConfigError("--executor ray needs Ray: pip install 'fewshotgait[ray]'") from None
        self.ray = ray
        self._own = not ray.is_initialized()
        if self._own:
            kwargs = {"address": self.address} if self.address else {"num_cpus": self.workers}
            ray.init(include_dashboard=False, log_to_driver=False, configure_logging=False, **kwargs)
        self._job_ref = ray.put(self.job(harness))
        self._shipped: dict = {}
        options = {"num_cpus": 1, "max_retries": self.retries, "retry_exceptions": False}
        self._pretrain = ray.remote(**options)(pretrain_job)
        self._cell = ray.remote(**options)(cell_job)

    def stop(self) -> None:
        if getattr(self, "_own", False):
            self.ray.shutdown()

    def ship(self, key, artifact):
        # Into the object store once per artifact; cells get a reference.
        if key not in self._shipped:
            self._shipped[key] = self.ray.put(artifact)
        return self._shipped[key]

    def map(self, kind: str, items: list, args_of):
        remote = self._pretrain if kind == "pretrain" else self._cell
        refs = {remote.remote(self._job_ref, *args_of(item)): item for item in items}
        pending = list(refs)
        while pending:
            done, pending = self.ray.wait(pending, num_returns=1)
            ref = done[0]
            try:
                result = self.ray.get(ref)
            except Exception as exc:  # the worker died more often than max_retries, or similar
                result = exc
            yield refs[ref], result


def make_executor(kind: str, workers: int | None = None, address: str | None = None):
    """None for the in-process default; a pool executor otherwise."""
    if kind not in EXECUTORS:
        raise ConfigError(f"unknown executor {kind!r} (expected one of {', '.join(EXECUTORS)})")
    if kind == "local":
        if address:
            raise ConfigError("--address needs --executor ray")
        return None
    workers = workers or os.cpu_count() or 1
    if kind == "processes":
        if address:
            raise ConfigError("--address needs --executor ray")
        return ProcessExecutor(workers)
    return RayExecutor(workers, address)
