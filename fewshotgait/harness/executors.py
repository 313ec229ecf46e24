"""Where a suite's cells are computed: in-process (the default), a local process pool, or Ray.

The driver keeps every responsibility that makes results trustworthy: it decides which cells
are left, saves pre-training artifacts, and appends records as cells complete. Workers only
compute: a pre-training job returns an artifact, and a cell job returns its records. Each
pre-training artifact is computed once, on one worker, and then shipped to every cell that
needs it (pickled to a pool worker, or put in Ray's object store), never recomputed per cell.
Workers rebuild the dataset's windows once per process and cache them.

Every job applies the driver's compute environment (`compute_environment`: torch's intra-op
thread count, flush-to-zero of denormals, the thread-pool environment variables) before it
computes, because the thread count changes the order of floating-point sums and so the low
bits, which meta-training amplifies. This matters under Ray: at the start of every task, a Ray
worker sets OMP_NUM_THREADS and torch's thread count to the task's num_cpus (1) unless
OMP_NUM_THREADS was set, so a worker that applied the thread count once, on its first task,
computed its later tasks with one thread. Which tasks those were depended on scheduling, hence
records that differed from run to run. The Ray tasks therefore also carry the driver's
variables and RAY_NUM_THREADS_ENV_VARS="" (which turns that override off) in their runtime_env,
and each asks Ray for as many CPUs as the driver's thread count, so that a node runs no more tasks
at once than its cores hold. Before anything runs, every node of the cluster must compute as the
driver (harness.nodes: the same package, torch and CPU kernels), or the run is refused.

On run.device = cuda every worker computes on the one GPU that "cuda" names (a spawned process
opens its own CUDA context on it; a Ray task asks for 1/workers of a GPU, without which Ray would hide
the GPU from it). Artifacts travel between processes on the CPU and are moved onto the device
where they are used, so no CUDA tensor is ever pickled.

A job that fails on a worker is retried up to `retries` times: a worker that dies, or an
exception outside the method's own code. Then its cells are recorded as failed, and the run
never hangs. A method's own exceptions are already failed records, so they are not retried.
"""
from __future__ import annotations

import concurrent.futures as futures
import contextlib
import functools
import json
import multiprocessing
import os
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import torch

from fewshotgait.config.tree import Config
from fewshotgait.engine.device import on_device, thread_count
from fewshotgait.errors import ConfigError, describe
from fewshotgait.util.atomic import atomic_write_text
from fewshotgait.util.hashing import stable_hash
from fewshotgait.harness.cells import Harness, MethodFailure
from fewshotgait.harness.nodes import ALLOW_VARIABLE, allowed_differences, check_cluster
from fewshotgait.training import Pretrained

EXECUTORS = ("auto", "local", "processes", "ray")
# Overrides what "auto" chooses (a lab's cluster, a test suite): one of the other EXECUTORS.
EXECUTOR_ENV = "FEWSHOTGAIT_EXECUTOR"

# Per worker process: the harness rebuilt from the shipped config and dataset (one per run),
# and, in a pool worker, the job its initializer received.
_WORKER: dict = {}
_POOL: dict = {}


@dataclass(frozen=True)
class Job:
    """What a worker needs to rebuild the harness: shipped once per worker, not per cell."""

    key: str  # a hash of the whole configuration and the data
    config: Config
    dataset: object
    compute: dict  # compute_environment() of the driver
    fold_configs: dict | None = None  # Harness.fold_configs: each fold's own tuned values (nested selection)


# Variables read by the thread pools and kernels torch and numpy use (OpenMP, MKL, oneDNN,
# OpenBLAS): the driver's values go to Ray workers, which do not inherit the driver's environment.
COMPUTE_ENV_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMEXPR_NUM_THREADS",
                    "OMP_DYNAMIC", "OMP_WAIT_POLICY", "OMP_PROC_BIND", "OMP_PLACES", "KMP_AFFINITY", "MKL_CBWR",
                    "MKL_ENABLE_INSTRUCTIONS", "DNNL_MAX_CPU_ISA", "ONEDNN_MAX_CPU_ISA", "ATEN_CPU_CAPABILITY")


def _flushes_denormals() -> bool:
    # No getter exists: a product whose exact value is denormal is 0 when flush-to-zero is on.
    return float(torch.tensor([1e-30]) * torch.tensor([1e-10])) == 0.0


def compute_environment(threads="auto") -> dict:
    """What decides this process's floating-point results besides the inputs, with torch's thread count
    as run.threads `threads` asks ("auto": this process's)."""
    return {"threads": thread_count(threads), "flush_denormal": _flushes_denormals(),
            "env": {name: os.environ[name] for name in COMPUTE_ENV_VARS if name in os.environ}}


def apply_compute_environment(compute: dict) -> None:
    """Make this process compute as the one that measured `compute` (called by every job)."""
    for name, value in compute["env"].items():
        os.environ[name] = value
    if torch.get_num_threads() != compute["threads"]:
        torch.set_num_threads(compute["threads"])
    if _flushes_denormals() != compute["flush_denormal"]:
        torch.set_flush_denormal(compute["flush_denormal"])


def worker_harness(job: Job) -> Harness:
    """This worker's harness for `job` (rebuilt once per job, its compute environment applied on every
    call): what a function handed to `_Driver.map` computes with."""
    return _worker_harness(job)


def _worker_harness(job: Job) -> Harness:
    # Every call, not once per process: Ray resets the thread count at the start of each task.
    apply_compute_environment(job.compute)
    if _WORKER.get("key") != job.key:
        from fewshotgait.harness.registry import discover
        from fewshotgait.results.run_folder import RunFolder
        from fewshotgait.util.progress import Progress

        _WORKER.clear()
        _WORKER["key"] = job.key
        # The folder is never written by a worker: artifacts and records go back to the driver.
        _WORKER["harness"] = Harness(job.config, discover(), job.dataset, RunFolder(os.devnull),
                                     Progress(enabled=False))
        _WORKER["harness"].fold_configs = dict(job.fold_configs or {})
    return _WORKER["harness"]


def pretrain_job(job: Job, name: str, held_out: str):
    harness = _worker_harness(job)
    fold = next(f for f in harness.folds if f.held_out == held_out)
    try:
        with harness.scoped(held_out):
            artifact = harness.compute_pretrained(harness.method_of(name), fold)
        return Pretrained(on_device(artifact.params, "cpu"), on_device(artifact.buffers, "cpu"), artifact.info)
    except MethodFailure as exc:
        return exc
    except Exception as exc:  # the method's own failure: its cells are recorded as failed
        return MethodFailure(f"pretrain failed: {describe(exc)}")


def cell_job(job: Job, name: str, held_out: str, repeat: int, pretrained) -> list[dict]:
    harness = _worker_harness(job)
    fold = next(f for f in harness.folds if f.held_out == held_out)
    if isinstance(pretrained, Pretrained):
        pretrained = harness.on_device(pretrained)
    return harness.cell_records(fold, name, repeat, pretrained)


def _pool_init(job: Job) -> None:
    _POOL["job"] = job
    if hasattr(signal, "pthread_sigmask"):  # a worker is spawned inside _signals_deferred, and inherits its mask
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})
    _exit_with_parent()


def _exit_with_parent(poll_s: float = 1.0) -> None:
    """End this pool worker when the driver is gone. A driver killed (SIGKILL, or SIGTERM before it could
    stop its pool) leaves its workers computing jobs whose results nobody reads, on the cores the re-run
    needs: a worker that finds itself re-parented exits at once."""
    parent = os.getppid()

    def watch():
        while True:
            time.sleep(poll_s)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, name="fewshotgait-parent-watch", daemon=True).start()


def _pool_pretrain(name: str, held_out: str):
    return pretrain_job(_POOL["job"], name, held_out)


def _pool_cell(name: str, held_out: str, repeat: int, pretrained):
    return cell_job(_POOL["job"], name, held_out, repeat, pretrained)


def _pool_call(function, *args):
    return function(_POOL["job"], *args)


def call_job(job: Job, function, *args):
    """A job of a layer above the harness (tuning: one outer fold's searches): function(job, *args),
    a module-level function, so that it travels by name."""
    return function(job, *args)


def received_artifact(harness: Harness, key: str, result):
    """What a pre-training job returned, saved by the driver: the artifact, or its MethodFailure."""
    if not isinstance(result, Exception):
        try:
            harness.folder.save_artifact(key, result)
            result.info["cached"] = False
        except TypeError as exc:  # the method's artifact holds what a safe file cannot
            result = MethodFailure(f"pretrain failed: {describe(exc)}")
    else:
        result = result if isinstance(result, MethodFailure) else MethodFailure(
            f"pretrain failed on a worker: {describe(result)}")
    harness.progress.log(f"pre-trained {key}")
    if isinstance(result, Pretrained):
        harness.note_left_out_tasks(key, result)
    return result


class _Driver:
    """The part common to pools: schedule pre-training, then cells, with bounded retries."""

    retries = 2

    def __init__(self, workers: int):
        if workers < 1:
            raise ConfigError(f"--workers must be at least 1, got {workers}")
        self.workers = workers

    def job(self, harness: Harness) -> Job:
        # Not an identity: the key a worker rebuilds its harness on, so any difference at all counts.
        folds = {k: c.to_dict() for k, c in sorted(harness.fold_configs.items())}
        return Job(stable_hash({"config": harness.config.to_dict(), "data": harness.fingerprint, "folds": folds}),
                   harness.config, harness.dataset, compute_environment(harness.config.run.threads),
                   dict(harness.fold_configs))

    def execute(self, harness: Harness, todo):
        """Yield (fold, name, repeat, records) as cells complete."""
        folds = {f.held_out: f for f in harness.folds}
        # Pre-training: one job per artifact that the run folder does not hold yet.
        needed: dict[str, tuple[str, str]] = {}
        artifacts: dict[str, object] = {}
        for fold, name, _ in todo:
            try:
                with harness.scoped(fold.held_out):
                    key = harness.pretrain_key(harness.method_of(name), fold)[0]
            except MethodFailure as exc:
                artifacts[f"broken:{name}"] = exc
                continue
            if key not in artifacts and key not in needed:
                with harness.scoped(fold.held_out):
                    cached = harness.cached_artifact(harness.method_of(name), fold)
                if cached is not None:
                    cached.info["cached"] = True
                    artifacts[key] = cached
                else:
                    needed[key] = (name, fold.held_out)

        def key_of(fold, name):
            try:
                with harness.scoped(fold.held_out):
                    return harness.pretrain_key(harness.method_of(name), fold)[0]
            except MethodFailure:
                return f"broken:{name}"

        # Each cell is ready as soon as its artifact exists (cached, broken, or the moment its
        # pre-training job returns), and a free worker takes a ready cell before any pre-training
        # (`next_entry`): records appear while pre-training goes on, not at its end.
        waiting: dict[str, list] = {}
        first = []
        for cell in todo:
            key = key_of(cell[0], cell[1])
            if key in artifacts:
                first.append(("cell", cell))
            else:
                waiting.setdefault(key, []).append(cell)
        first += [("pretrain", item) for item in needed.items()]

        def args_of(entry):
            kind, item = entry
            if kind == "pretrain":
                return item[1]
            fold, name, repeat = item
            key = key_of(fold, name)
            return name, fold.held_out, repeat, self.ship(key, artifacts[key])

        def follow(entry, result):
            kind, item = entry
            return [("cell", cell) for cell in waiting.pop(item[0], [])] if kind == "pretrain" else []

        self.start(harness)
        finished = False
        try:
            for (kind, item), result in self.stream(first, args_of, follow):
                if kind == "pretrain":
                    artifacts[item[0]] = received_artifact(harness, item[0], result)
                    continue
                fold, name, repeat = item
                if isinstance(result, Exception):  # infrastructure, after the retries
                    result = [harness.failed_record(fold, name, repeat, f"worker failed: {describe(result)}")]
                harness.progress.cell(f"{fold.held_out} {name} repeat {repeat} (done on a worker)")
                yield folds[fold.held_out], name, repeat, result
            finished = True
        finally:
            self.stop(abort=not finished)  # interrupted: the jobs in flight are abandoned, not waited for

    def map(self, kind: str, items: list, args_of):
        """Yield (item, result) as jobs of one kind complete (stream without follow-ups)."""
        for (_, item), result in self.stream([(kind, item) for item in items], lambda entry: args_of(entry[1])):
            yield item, result

    def ship(self, key, artifact):
        return artifact


def next_entry(entries: list, pending: list) -> int:
    """Which pending job a free worker takes: the first ready cell, else the first job in order.
    Jobs go to the workers only as workers free up (never all queued at once), so a cell whose
    artifact has just been pre-trained is not queued behind the pre-training submitted before it.
    Scheduled with the paper suite's measured job times (scripts/pool_schedule.py) it gives the
    first records after one MAML pre-training instead of at the end of all of them, for the same
    wall time: the short supervised and RI jobs that end each fold fill the other worker."""
    for position, i in enumerate(pending):
        if entries[i][0] == "cell":
            return pending.pop(position)
    return pending.pop(0)


@contextlib.contextmanager
def _signals_deferred():
    """SIGINT and SIGTERM held back for the duration and delivered right after it. A pool spawns a worker
    inside submit() and writes the worker's start-up data (the job, with the dataset) into its pipe; an
    interrupt in the middle of that write left the worker a truncated pickle, and its traceback on the
    user's terminal."""
    if not hasattr(signal, "pthread_sigmask") or threading.current_thread() is not threading.main_thread():
        yield
        return
    held = {signal.SIGINT, signal.SIGTERM}
    before = signal.pthread_sigmask(signal.SIG_BLOCK, held)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, before)


class ProcessExecutor(_Driver):
    """A local process pool (spawned processes: forking a process that holds torch threads can hang)."""

    def start(self, harness: Harness) -> None:
        self._job = self.job(harness)
        self._pool = self._new_pool()

    def _new_pool(self):
        return futures.ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("spawn"),
                                           initializer=_pool_init, initargs=(self._job,))

    def stop(self, abort: bool = False) -> None:
        """Shut the pool down; `abort` (an interrupted run) terminates the workers instead of waiting for
        the jobs they are computing, whose results would go nowhere."""
        if abort:  # SIGKILL: a worker holds nothing to clean up (the driver writes every result)
            for process in list((getattr(self._pool, "_processes", None) or {}).values()):
                process.kill()
        self._pool.shutdown(wait=not abort, cancel_futures=True)

    @staticmethod
    def function(kind):
        if callable(kind):  # a function(job, *args) of its own (call_job)
            return functools.partial(_pool_call, kind)
        return _pool_pretrain if kind == "pretrain" else _pool_cell

    def stream(self, entries: list, args_of, follow=None):
        """Yield ((kind, item), result) as jobs complete; follow(entry, result), called after each,
        returns more (kind, item) entries. A job is submitted when a worker is free (next_entry).

        When a worker dies the pool breaks and every job in flight fails with it. Those jobs
        then run one at a time, so that only the one that kills its worker is charged a retry.
        """
        entries = list(entries)
        attempts = [0] * len(entries)
        pending, suspects, running = list(range(len(entries))), [], {}
        alone = False

        def submit(i):
            kind, _ = entries[i]
            with _signals_deferred():  # a submit may spawn a worker and write its start-up data
                running[self._pool.submit(self.function(kind), *args_of(entries[i]))] = i

        while pending or suspects or running:
            if not running:
                alone = bool(suspects)
                if alone:
                    submit(suspects.pop(0))
            if not alone and not suspects:
                while pending and len(running) < self.workers:
                    submit(next_entry(entries, pending))
            done, _ = futures.wait(list(running), return_when=futures.FIRST_COMPLETED)
            broken = False
            finished = []
            while done:
                for future in done:
                    i = running.pop(future)
                    try:
                        finished.append((i, future.result()))
                    except futures.process.BrokenProcessPool as exc:
                        broken = True
                        if not alone:
                            suspects.append(i)
                            continue
                        attempts[i] += 1
                        if attempts[i] <= self.retries:
                            suspects.insert(0, i)
                            continue
                        finished.append((i, exc))
                    except Exception as exc:  # pickling or other infrastructure trouble
                        attempts[i] += 1
                        if attempts[i] <= self.retries:
                            pending.append(i)
                            continue
                        finished.append((i, exc))
                # A broken pool fails every job in flight: collect them all before a fresh pool.
                done = futures.wait(list(running))[0] if broken and running else set()
            for i, result in finished:
                yield entries[i], result
                for entry in (follow(entries[i], result) if follow else []):
                    entries.append(entry)
                    attempts.append(0)
                    pending.append(len(entries) - 1)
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
        job = self.job(harness)
        allowed = allowed_differences()  # bad input before Ray starts
        # RAY_NUM_THREADS_ENV_VARS="" stops Ray from setting OMP_NUM_THREADS (and torch's thread
        # count) to num_cpus in each task; the driver's own variables follow the tasks to any node.
        runtime_env = {"env_vars": {**job.compute["env"], "RAY_NUM_THREADS_ENV_VARS": ""}}
        # A task computes with the driver's thread count, so it asks Ray for that many CPUs: a node
        # then runs as many tasks at once as its CPUs hold (num_cpus=1 oversubscribed its cores).
        threads = job.compute["threads"]
        options = {"num_cpus": threads, "max_retries": self.retries, "retry_exceptions": False}
        if harness.device == "cuda":  # every task shares the GPU (module docstring)
            options["num_gpus"] = 1 / self.workers
        self._own = not ray.is_initialized()
        if self._own:  # the job's runtime_env: workers start with it
            # No --address: a new local instance of its own ("local"), never whatever cluster was last
            # started on this machine (Ray's default for no address: /tmp/ray/ray_current_cluster), which
            # also refused the num_cpus below with a traceback.
            kwargs = {"address": self.address} if self.address else {"address": "local",
                                                                      "num_cpus": self.workers * threads}
            ray.init(include_dashboard=False, log_to_driver=False, configure_logging=False,
                     runtime_env=runtime_env, **kwargs)
        else:  # a Ray the caller started: the tasks carry it
            options["runtime_env"] = runtime_env
        self.check_nodes(harness, allowed)
        self._job_ref = ray.put(job)
        self._shipped: dict = {}
        self._options = options
        self._pretrain = ray.remote(**options)(pretrain_job)
        self._cell = ray.remote(**options)(cell_job)
        self._call = ray.remote(**options)(call_job)

    def check_nodes(self, harness: Harness, allowed: tuple[str, ...]) -> None:
        """Refuse a cluster with a node that does not compute as the driver (harness.nodes); a
        difference accepted by name is written to the run folder's nodes.json and logged."""
        try:
            report = check_cluster(self.ray, allowed)
        except ConfigError:
            self.stop()
            raise
        if harness.folder.path != Path(os.devnull) and harness.folder.path.is_dir():
            atomic_write_text(harness.folder.path / "nodes.json", json.dumps(report, indent=2) + "\n")
        for node_id, diff in report["differences"].items():
            harness.progress.log(f"Ray node {report['nodes'][node_id].get('host', '?')} differs in"
                                 f" {', '.join(diff)}: allowed by {ALLOW_VARIABLE}")

    def stop(self, abort: bool = False) -> None:
        if getattr(self, "_own", False):  # a local instance of its own: its workers end with it
            self.ray.shutdown()

    def ship(self, key, artifact):
        # Into the object store once per artifact; cells get a reference.
        if key not in self._shipped:
            self._shipped[key] = self.ray.put(artifact)
        return self._shipped[key]

    def stream(self, entries: list, args_of, follow=None):
        """As ProcessExecutor.stream (Ray retries a task whose worker died itself, max_retries): a job is
        submitted when the cluster has room for it (slots), the ready cells first (next_entry)."""
        entries, pending, refs = list(entries), list(range(len(entries))), {}

        def submit(i):
            entry = entries[i]
            kind = entry[0]
            if callable(kind):  # a function(job, *args) of its own (call_job)
                refs[self._call.remote(self._job_ref, kind, *args_of(entry))] = entry
                return
            remote = self._pretrain if kind == "pretrain" else self._cell
            refs[remote.remote(self._job_ref, *args_of(entry))] = entry

        while pending or refs:
            room = self.slots() if pending else 0  # asked every round: a cluster may grow or shrink
            while pending and len(refs) < room:
                submit(next_entry(entries, pending))
            done, _ = self.ray.wait(list(refs), num_returns=1)
            entry = refs.pop(done[0])
            try:
                result = self.ray.get(done[0])
            except Exception as exc:  # the worker died more often than max_retries, or similar
                result = exc
            yield entry, result
            for more in (follow(entry, result) if follow else []):
                entries.append(more)
                pending.append(len(entries) - 1)

    def slots(self) -> int:
        """How many tasks the cluster computes at once: its CPUs over each task's num_cpus, and on a GPU
        at most `workers` (each task asks for 1/workers of it); at least 1."""
        resources = self.ray.cluster_resources()
        count = int(resources.get("CPU", 0) // self._options["num_cpus"])
        if "num_gpus" in self._options:
            count = min(count, self.workers)
        return max(1, count)


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity where the platform says, else the CPU count)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def auto_executor(device: str | None = None, address: str | None = None) -> str:
    """What --executor auto runs on: $FEWSHOTGAIT_EXECUTOR when set; Ray when an address is given;
    this process on a GPU (workers would share it) or on one core; else a pool of one worker per core,
    which with run.threads = 1 is the fastest layout measured on the paper suite (docs/PERFORMANCE.md,
    "Executors and threads")."""
    chosen = os.environ.get(EXECUTOR_ENV, "").strip()
    if chosen:
        if chosen not in EXECUTORS or chosen == "auto":
            raise ConfigError(f"${EXECUTOR_ENV}: unknown executor {chosen!r} (expected one of"
                              f" {', '.join(e for e in EXECUTORS if e != 'auto')})")
        return chosen
    if address:
        return "ray"
    on_gpu = device == "cuda" or (device in (None, "auto") and torch.cuda.is_available())
    return "local" if on_gpu or usable_cores() < 2 else "processes"


def make_executor(kind: str, workers: int | None = None, address: str | None = None, device: str | None = None):
    """None for the in-process default; a pool executor otherwise. `device`: the run's run.device, which
    "auto" looks at (None: CUDA if torch sees it)."""
    if kind not in EXECUTORS:
        raise ConfigError(f"unknown executor {kind!r} (expected one of {', '.join(EXECUTORS)})")
    if kind == "auto":
        kind = auto_executor(device, address)
    if kind == "local":
        if address:
            raise ConfigError("--address needs --executor ray")
        return None
    workers = workers or usable_cores()
    if kind == "processes":
        if address:
            raise ConfigError("--address needs --executor ray")
        return ProcessExecutor(workers)
    return RayExecutor(workers, address)


def describe_executor(executor, threads="auto") -> str:
    """The progress log's line on where a run computes, on how many threads (run.threads `threads`)."""
    count = thread_count(threads)
    words = f"{count} torch thread{'s' if count != 1 else ''}"
    own = " (the process's own count)" if threads == "auto" else ""
    if executor is None:
        return f"this process (local), {words}{own}"
    kind = "a local process pool (processes)" if isinstance(executor, ProcessExecutor) else "Ray (ray)"
    return f"{kind}, {executor.workers} worker{'s' if executor.workers != 1 else ''}, {words} each{own}"
