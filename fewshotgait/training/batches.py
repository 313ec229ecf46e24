"""Sampling windows for training: the windows and labels of end frames, a model's deployment BatchNorm
statistics over the training windows, and the support and query sets of meta-training tasks."""
from __future__ import annotations

import numpy as np
import torch

from fewshotgait import model
from fewshotgait.data.windows import (Task, WindowedData, contiguous_support_places, contiguous_support_query,
                                     sample_support_query)
from fewshotgait.errors import DataError
from fewshotgait.engine import metagrad as engine
from fewshotgait.model import Labels


def windows_and_labels(data: WindowedData, ends) -> tuple[torch.Tensor, Labels]:
    return data.inputs(ends), Labels(*data.labels(ends))

def population_stats(params, buffers, data: WindowedData, tasks: list[Task], count: int,
                     rng: np.random.Generator) -> dict:
    """Buffers with BatchNorm statistics over `count` random training windows (the deployment
    statistics of a pre-trained model: they exist before any new subject is seen)."""
    ends = np.concatenate([t.window_ends(data.window) for t in tasks])
    ends = rng.choice(ends, size=min(count, len(ends)), replace=False)
    chunks = (data.inputs(ends[i:i + 4096]) for i in range(0, len(ends), 4096))
    mean, var = model.population_bn_stats(params, buffers, chunks)
    return {**buffers, "bn_mean": mean, "bn_var": var}

def meta_training_tasks(tasks: list[Task], window: int, n_support: int, support: str,
                        query: bool = True) -> tuple[list[Task], dict]:
    """The trials that can be a meta-training task, and what the artifact's info says of the others.

    A random support draws from any trial. A contiguous one needs n_support consecutive windows and,
    with a query, one window sharing no frame with them (contiguous_support_places). A trial too short
    for that (HuGaDB's single stair flights are 1.7-6.5 s) is left out of the tasks, never drawn
    from, and named in the info ("tasks_left_out"); its windows still count in the deployment BatchNorm
    statistics. Where every trial fits, the tasks and so the draws are those of before this rule."""
    if support != "contiguous":
        return list(tasks), {}
    if query:
        fits = [len(contiguous_support_places(t, window, n_support)) > 0 for t in tasks]
        need = f"a contiguous support of {n_support} windows and a query need at least {n_support + window} windows"
    else:
        fits = [len(t.window_ends(window)) >= n_support for t in tasks]
        need = f"a contiguous support of {n_support} windows needs at least {n_support} windows"
    kept = [t for t, ok in zip(tasks, fits) if ok]
    left_out = [f"{t.subject}/{t.trial}" for t, ok in zip(tasks, fits) if not ok]
    if not kept:
        raise DataError(f"no training trial is long enough to be a meta-training task ({need}); the longest has"
                        f" {max((len(t.window_ends(window)) for t in tasks), default=0)} windows")
    return kept, ({"tasks_left_out": left_out, "tasks_left_out_because": need} if left_out else {})


def task_batch(data: WindowedData, tasks: list[Task], n_support: int, n_query: int,
               rng: np.random.Generator, support: str = "random", inner_batch: int | None = None) -> engine.TaskBatch:
    """Support and query sets of `tasks` (sample_support_query, or contiguous_support_query for support =
    "contiguous"). With inner_batch (a mini-batch inner step, whose batches are consecutive slices of
    the support as stored) each task's support windows are stored in a random order."""
    draw = contiguous_support_query if support == "contiguous" else sample_support_query
    support_ends, query_ends = zip(*(draw(t, data.window, n_support, n_query, rng) for t in tasks))
    support_ends, query_ends = np.stack(support_ends), np.stack(query_ends)
    if inner_batch and inner_batch < n_support:
        support_ends = np.stack([rng.permutation(ends) for ends in support_ends])
    xs, ys = windows_and_labels(data, support_ends.reshape(-1))
    xq, yq = windows_and_labels(data, query_ends.reshape(-1))
    b = len(tasks)
    return engine.TaskBatch(xs.reshape(b, n_support, *xs.shape[1:]), Labels(*(t.reshape(b, n_support) for t in ys)),
                            xq.reshape(b, n_query, *xq.shape[1:]), Labels(*(t.reshape(b, n_query) for t in yq)))

# ------------------------------------------------------------------------------ Reptile
def support_ends(task: Task, window: int, n: int, how: str, rng: np.random.Generator) -> np.ndarray:
    """One task's support windows (no query): `n` consecutive windows at a random place ("contiguous"),
    or n drawn at random from the trial ("random", with replacement only if too few)."""
    ends = task.window_ends(window)
    if how == "contiguous":
        if len(ends) < n:
            raise ValueError(f"trial {task.subject}/{task.trial}: {len(ends)} windows, too few for a support of {n}")
        start = int(rng.integers(0, len(ends) - n + 1))
        return ends[start:start + n]
    return rng.choice(ends, size=n, replace=len(ends) < n)
