"""MAML / FOMAML meta-gradients and SGD fine-tuning, on torch.autograd and torch.func.

Reads like learn2learn's `clone(); adapt(loss)`, without module state:

    adapted = adapt(params, buffers, x_spt, y_spt, lr, steps, create_graph=True)
    query_loss = model.loss(adapted, buffers, x_qry, y_qry)

Two layers:
- generic: `sgd` and `maml_grad` take any `loss_fn(params, data) -> scalar`, where data is a pytree
  (for the DCNN, (x, Labels)).  The closed-form tests run through this same code.
- DCNN: `adapt`, `meta_loss_and_grad`, `MetaLearner`, `finetune_trajectory` bind model.loss.

Three paths behind one API, equal to float precision:
- per task (the default): a loop with plain torch.autograd.grad(create_graph=True), one backward
  per task (the learn2learn computation, and the reference the others are tested against);
- batched (MetaConfig.batched): torch.func.vmap over tasks of torch.func.grad_and_value of the
  per-task query loss, whose inner step uses torch.func.grad (autograd.grad does not work under
  vmap);
- fused (MetaConfig.fused): fewshotgait.engine.fused, the DCNN's conv + BatchNorm + Linear folded into
  one affine map per task and the whole meta-batch computed at once with a hand-written inner
  gradient (several times faster on CPU; `fewshotgait bench` measures it). It covers the DCNN
  with any number of full-batch inner steps, any adapted subset and any step sizes; a mini-batch
  inner step (MetaConfig.inner_batch) or another model runs the per-task loop.

Inner loops beyond MAML's (Meta-SGD, MAML++'s LSLR, ANIL) are StepSizes: one dict per inner step
of the names it adapts and their step sizes (0-d or per element). meta_loss_and_grad(step_sizes=...)
also returns the gradient with respect to every step size; inner_adapt is the inner loop alone
(theta' of one task, e.g. Reptile's theta' - theta); MetaLearner(step_sizes=...) meta-learns them with
theta; training.finetune_many(step_sizes=...) fine-tunes with them.

No input dict or tensor is ever written to.  First order takes the inner gradient at detached
parameters, so theta' = theta - a * stopgrad(g), d theta'/d theta = I, and the meta-gradient is
grad L_q(theta') (no double-backward graph is built).
"""
from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Collection
from dataclasses import dataclass
from typing import Any, NamedTuple

import torch
import torch.utils._pytree as pytree
from torch import Tensor
from torch.func import grad, grad_and_value, vmap

from fewshotgait import model
from fewshotgait.engine import fused
from fewshotgait.model import BNStats, Buffers, Labels, LossWeights, Params

LossFn = Callable[[Params, Any], Tensor]

#: Learned (or given) inner step sizes: one dict per inner step j = 0..N-1, name -> a tensor
#: broadcastable to that parameter (0-d: one step size for the tensor, per layer as in MAML++'s LSLR;
#: the parameter's shape: per element, as in Meta-SGD). A name absent from step j's dict is not
#: adapted at step j (ANIL: only the heads). Any step-rule scale (the "sum" rule's n_support) is the
#: caller's to apply before.
StepSizes = list[dict[str, Tensor]]

#: meta_loss_and_grad calls by the path they took: "fused", or "per_task" (the loop, or its vmap
#: with MetaConfig.batched), which MetaConfig(fused=True) also takes, silently, where
#: fused_applies is false. Tests that compare the paths read this, so that a fallback fails them.
META_GRAD_PATHS: Counter[str] = Counter()


@dataclass(frozen=True)
class MetaConfig:
    inner_lr: float = 0.01  # alpha
    inner_steps: int = 1
    first_order: bool = False  # FOMAML: drop the Hessian term
    batched: bool = False  # vmap over the meta-batch instead of a loop over tasks; same result
    fused: bool = False  # fewshotgait.engine.fused (folded first layer, all tasks at once); same result
    # BatchNorm of the query loss: "own" (the query's batch statistics) or "support" (the support set's
    # at the adapted parameters, differentiated: what a deployed model with calibration statistics does)
    query_bn: str = "own"
    # An inner step of mini-batches of this many support windows (consecutive slices of the support as
    # it is stored, which meta-training shuffles), each normalised with the whole support set's
    # statistics; None: one full-batch update.
    inner_batch: int | None = None


class TaskBatch(NamedTuple):
    x_support: Tensor  # (B, n, C, k)
    y_support: Labels  # fields (B, n)
    x_query: Tensor  # (B, m, C, k)
    y_query: Labels  # fields (B, m)


def _detach(params: Params) -> Params:
    return {k: v.detach() for k, v in params.items()}


def _trainable_names(params: Params, trainable: Collection[str] | None) -> list[str]:
    if trainable is None:
        return list(params)
    unknown = set(trainable) - set(params)
    if unknown:
        raise KeyError(f"trainable names not in params: {sorted(unknown)}")
    return [k for k in params if k in trainable]


def check_step_sizes(params: Params, step_sizes: StepSizes, trainable: Collection[str] | None = None) -> None:
    """KeyError for a step-size name that is not a parameter, ValueError for one outside `trainable`
    (with step sizes, their names say what adapts; `trainable` may only confirm it) or for no step."""
    if len(step_sizes) == 0:
        raise ValueError("step_sizes needs at least one inner step")
    names = set().union(*(set(sizes) for sizes in step_sizes))
    unknown = names - set(params)
    if unknown:
        raise KeyError(f"step-size names not in params: {sorted(unknown)}")
    if trainable is not None and names - set(trainable):
        raise ValueError(f"step sizes for names outside trainable: {sorted(names - set(trainable))}")


def _step_size_leaves(step_sizes: StepSizes, like: Tensor, requires_grad: bool) -> StepSizes:
    """Fresh leaf copies of the step sizes (never requires_grad_ on the caller's tensors)."""
    return [{k: torch.as_tensor(v, dtype=like.dtype, device=like.device).detach().requires_grad_(requires_grad)
             for k, v in sizes.items()} for sizes in step_sizes]


# ---------------------------------------------------------------------------------------------
# Generic: any loss_fn(params, data)
# ---------------------------------------------------------------------------------------------


def sgd(
    loss_fn: LossFn,
    params: Params,
    data: Any,
    lr: float,
    steps: int,
    *,
    create_graph: bool,
    trainable: Collection[str] | None = None,
    functional: bool = False,
) -> Params:
    """`steps` full-batch SGD steps on loss_fn(., data); returns a new dict.

    create_graph=True keeps the result differentiable through the gradients (second order);
    False stops gradients through them (first order; the result still depends on params as
    params - lr * constant).  Names outside `trainable` are passed through as the same tensors.
    functional=False takes gradients with torch.autograd.grad (plain autograd; ~25% faster on
    CPU); True with torch.func.grad, which also works inside vmap / torch.func.grad.
    """
    names = _trainable_names(params, trainable)
    for _ in range(steps):
        # Without create_graph the gradient is a constant: take it at detached values so no
        # double-backward graph is recorded.
        at = params if create_graph else _detach(params)
        if functional:
            g = grad(lambda fast: loss_fn({**at, **fast}, data))({k: at[k] for k in names})
        else:
            g = _grad_at(loss_fn, at, data, names, create_graph)
        params = {**params, **{k: params[k] - lr * g[k] for k in names}}
    return dict(params)


def sgd_steps(
    loss_fn: LossFn,
    params: Params,
    data: Any,
    step_sizes: StepSizes,
    *,
    create_graph: bool,
    functional: bool = False,
) -> Params:
    """len(step_sizes) full-batch SGD steps with per-step, per-name step sizes; returns a new dict.

    theta_{j+1}[k] = theta_j[k] - step_sizes[j][k] * d loss_fn(theta_j, data) / d theta_j[k] for the
    names k in step_sizes[j]; the others pass through. create_graph and functional as `sgd`. The
    result is differentiable in the step sizes whenever they require grad, also with
    create_graph=False (first order: theta - a * stopgrad(g), whose d/da is -stopgrad(g)).
    """
    for sizes in step_sizes:
        names = [k for k in params if k in sizes]
        if not names:
            continue
        # The gradient must be the partial derivative at the current values. With create_graph a name
        # first adapted now (or again after a step without it) is a tensor that names adapted before
        # depend on, so autograd.grad with respect to it would be the total derivative through them:
        # take it at a fresh alias (a view) of each, which nothing else depends on.
        at = {k: (v.view_as(v) if k in sizes else v) for k, v in params.items()} if create_graph else _detach(params)
        if functional:
            g = grad(lambda fast: loss_fn({**at, **fast}, data))({k: at[k] for k in names})
        else:
            g = _grad_at(loss_fn, at, data, names, create_graph)
        params = {**params, **{k: params[k] - sizes[k] * g[k] for k in names}}
    return dict(params)


def _grad_at(loss_fn: LossFn, at: Params, data: Any, names: list[str], create_graph: bool) -> Params:
    """d loss_fn(at, data) / d at[names] with torch.autograd.grad."""
    # A tensor outside any graph cannot be differentiated: use a fresh leaf (never requires_grad_
    # on the caller's tensor, which would modify it).
    at = {k: v.detach().requires_grad_(True) if k in names and not v.requires_grad else v for k, v in at.items()}
    with torch.enable_grad():  # also when called under torch.no_grad (e.g. evaluation code)
        value = loss_fn(at, data)
        gs = torch.autograd.grad(value, [at[k] for k in names], create_graph=create_graph)
    return dict(zip(names, gs))


def maml_grad(
    loss_fn: LossFn,
    params: Params,
    support: Any,
    query: Any,
    *,
    lr: float,
    steps: int,
    first_order: bool = False,
    batched: bool = False,
    trainable: Collection[str] | None = None,
    query_fn: Callable[[Params, Any, Any], Tensor] | None = None,
    inner: Callable[[Params, Any, bool], Params] | None = None,
    step_sizes: StepSizes | None = None,
) -> tuple[Tensor, Params] | tuple[Tensor, Params, StepSizes]:
    """sum_i loss_fn(theta'_i, query_i), theta'_i = sgd(theta, support_i), and its grad w.r.t. theta.

    support, query: pytrees whose leaves have the task index on dim 0.  The value is returned
    detached.  batched=True vmaps the per-task function over tasks; False loops over them.
    `trainable` restricts the inner step; every parameter still gets a meta-gradient.
    query_fn(theta', support_i, query_i), when given, is the query loss instead of loss_fn(theta',
    query_i) (e.g. a query normalised with the support's statistics); inner(theta, support_i,
    functional), when given, is the inner adaptation instead of `steps` SGD steps on loss_fn.
    step_sizes, when given, replace lr, steps and trainable (sgd_steps: len(step_sizes) steps, each
    on its dict's names), and the result gains a third item: the gradient with respect to every step
    size (a list of dicts like step_sizes).
    """
    def task_query_loss(p: Params, lrs: StepSizes | None, s: Any, q: Any, functional: bool) -> Tensor:
        if inner is not None:
            adapted = inner(p, s, functional)
        elif lrs is not None:
            adapted = sgd_steps(loss_fn, p, s, lrs, create_graph=not first_order, functional=functional)
        else:
            adapted = sgd(loss_fn, p, s, lr, steps, create_graph=not first_order, trainable=trainable,
                          functional=functional)
        return loss_fn(adapted, q) if query_fn is None else query_fn(adapted, s, q)

    params = _detach(params)  # a pure function of values: the graph lives in here
    like = next(iter(params.values()))
    if batched and step_sizes is not None:
        lrs = _step_size_leaves(step_sizes, like, requires_grad=False)
        grad_fn = grad_and_value(lambda p, l, s, q: task_query_loss(p, l, s, q, functional=True), argnums=(0, 1))
        (grads, lr_grads), losses = vmap(grad_fn, in_dims=(None, None, 0, 0))(params, lrs, support, query)
        return (losses.sum(), {k: g.sum(0) for k, g in grads.items()},
                [{k: g.sum(0) for k, g in step.items()} for step in lr_grads])
    if batched:
        grad_fn = grad_and_value(lambda p, s, q: task_query_loss(p, None, s, q, functional=True))
        grads, losses = vmap(grad_fn, in_dims=(None, 0, 0))(params, support, query)
        return losses.sum(), {k: g.sum(0) for k, g in grads.items()}

    # Per task: plain autograd, one backward per task (frees each task's graph at once).
    theta = {k: v.requires_grad_(True) for k, v in params.items()}  # fresh leaves from _detach
    n_tasks = pytree.tree_leaves(support)[0].shape[0]
    if n_tasks == 0:
        raise ValueError("maml_grad needs at least one task")
    total = torch.zeros((), dtype=like.dtype, device=like.device)
    acc = {k: torch.zeros_like(v) for k, v in params.items()}
    lrs = None if step_sizes is None else _step_size_leaves(step_sizes, like, requires_grad=True)
    lr_leaves = [] if lrs is None else [v for step in lrs for v in step.values()]
    lr_acc = [torch.zeros_like(v) for v in lr_leaves]
    with torch.enable_grad():
        for i in range(n_tasks):
            s_i = pytree.tree_map(lambda t: t[i], support)
            q_i = pytree.tree_map(lambda t: t[i], query)
            value = task_query_loss(theta, lrs, s_i, q_i, functional=False)
            gs = torch.autograd.grad(value, list(theta.values()) + lr_leaves, allow_unused=True)
            for k, g in zip(theta, gs):
                if g is not None:
                    acc[k] += g
            for a, g in zip(lr_acc, gs[len(theta):]):
                if g is not None:
                    a += g
            total += value.detach()
    if lrs is None:
        return total, acc
    flat = iter(lr_acc)
    return total, acc, [{k: next(flat) for k in step} for step in lrs]


# ---------------------------------------------------------------------------------------------
# The DCNN
# ---------------------------------------------------------------------------------------------


def dcnn_loss_fn(
    buffers: Buffers, weights: LossWeights = LossWeights(), bn_stats: BNStats = "batch"
) -> LossFn:
    """model.loss as a loss_fn(params, (x, y))."""

    def loss_fn(params: Params, data: tuple[Tensor, Labels]) -> Tensor:
        x, y = data
        return model.loss(params, buffers, x, y, weights, bn_stats)

    return loss_fn


def adapt(
    params: Params,
    buffers: Buffers,
    x: Tensor,
    y: Labels,
    lr: float,
    steps: int,
    *,
    weights: LossWeights = LossWeights(),
    bn_stats: BNStats = "batch",
    create_graph: bool,
    trainable: Collection[str] | None = None,
    functional: bool = False,
) -> Params:
    """theta' after `steps` full-batch SGD steps on (x, y); differentiable (second order) when
    create_graph.  Call .backward() on a loss of the result to reach leaf params; pass
    functional=True to use it inside torch.func transforms (vmap, grad)."""
    return sgd(dcnn_loss_fn(buffers, weights, bn_stats), params, (x, y), lr, steps,
               create_graph=create_graph, trainable=trainable, functional=functional)


def inner_adapt(
    params: Params,
    buffers: Buffers,
    x: Tensor,
    y: Labels,
    step_sizes: StepSizes,
    weights: LossWeights = LossWeights(),
    bn_stats: BNStats = "batch",
    *,
    create_graph: bool,
    functional: bool = False,
) -> Params:
    """theta' of one task after len(step_sizes) full-batch SGD steps on model.loss(., x, y), step j
    moving the names of step_sizes[j] by their step sizes (sgd_steps): the inner loop of
    meta_loss_and_grad(step_sizes=...), for methods that use theta' directly (Reptile's theta' - theta)
    or fine-tune with learned step sizes. Differentiable in params (second order) when create_graph,
    and in any step size that requires grad in either case."""
    check_step_sizes(params, step_sizes)
    return sgd_steps(dcnn_loss_fn(buffers, weights, bn_stats), params, (x, y), step_sizes,
                     create_graph=create_graph, functional=functional)


def meta_loss_and_grad(
    params: Params,
    buffers: Buffers,
    tasks: TaskBatch,
    cfg: MetaConfig = MetaConfig(),
    weights: LossWeights = LossWeights(),
    *,
    trainable: Collection[str] | None = None,
    step_sizes: StepSizes | None = None,
) -> tuple[Tensor, Params] | tuple[Tensor, Params, StepSizes]:
    """Summed query loss over the meta-batch and its meta-gradient.

    BatchNorm uses batch statistics in the inner step (the support windows', as in the MAML paper);
    the outer loss uses the query windows' own (cfg.query_bn = "own") or the support windows' at the
    adapted parameters ("support"), per task, also under vmap.

    step_sizes (StepSizes), when given, replace cfg.inner_lr and cfg.inner_steps: len(step_sizes)
    inner steps, theta'_{j+1}[k] = theta'_j[k] - step_sizes[j][k] * d L_spt / d theta'_j[k] for the
    names k of step j (Meta-SGD, MAML++ LSLR, ANIL with only the heads' names); the result is then
    (loss, grads, step_size_grads), step_size_grads shaped like step_sizes: d(summed query loss) /
    d(step size). First order (cfg.first_order) keeps the inner gradients constant, and the step-size
    gradients are exact for that objective. Not with cfg.inner_batch (ValueError).
    """
    if step_sizes is not None:
        check_step_sizes(params, step_sizes, trainable)
        if cfg.inner_batch is not None:
            raise ValueError("step_sizes take full-batch inner steps: not with inner_batch")
    if cfg.fused and fused_applies(params, cfg, trainable, step_sizes):
        META_GRAD_PATHS["fused"] += 1
        names = _trainable_names(params, trainable)
        if step_sizes is None and cfg.inner_steps == 1 and len(names) == len(params):
            # One MAML step of every parameter: the band-operator path (W1' never formed).
            return fused.fused_meta_loss_and_grad(params, buffers, tasks, cfg.inner_lr, cfg.first_order, weights,
                                                  query_bn=cfg.query_bn)
        schedule = step_sizes if step_sizes is not None else [dict.fromkeys(names, cfg.inner_lr)] * cfg.inner_steps
        loss, grads, lr_grads = fused.fused_meta_loss_and_grad_steps(
            params, buffers, tasks, schedule, cfg.first_order, weights, query_bn=cfg.query_bn,
            step_size_grads=step_sizes is not None)
        return (loss, grads) if step_sizes is None else (loss, grads, lr_grads)
    META_GRAD_PATHS["per_task"] += 1
    loss_fn = dcnn_loss_fn(buffers, weights, "batch")
    query_fn = None
    if cfg.query_bn == "support":
        def query_fn(adapted, s, q):
            return model.loss(adapted, buffers, q[0], q[1], weights, model.batch_stats_of(adapted, buffers, s[0]))
    inner = None
    if cfg.inner_batch is not None:
        def inner(p, s, functional):
            return minibatch_adapt(p, buffers, s, cfg, weights, trainable, functional)
    return maml_grad(loss_fn, params, (tasks.x_support, tasks.y_support), (tasks.x_query, tasks.y_query), lr=cfg.inner_lr,
                     steps=cfg.inner_steps, first_order=cfg.first_order, batched=cfg.batched, trainable=trainable,
                     query_fn=query_fn, inner=inner, step_sizes=step_sizes)


def minibatch_adapt(p: Params, buffers: Buffers, support, cfg: MetaConfig, weights: LossWeights,
                    trainable: Collection[str] | None, functional: bool) -> Params:
    """cfg.inner_steps epochs of SGD at cfg.inner_lr on the mean loss of consecutive slices of
    cfg.inner_batch support windows (the fine-tuning "minibatch" rule; the order is the support's as
    stored), BatchNorm with the whole support set's statistics at the current parameters (as
    finetune_trajectory)."""
    x, y = support

    def loss_fn(q: Params, part) -> Tensor:
        start, stop = part
        stats = model.batch_stats_of(q, buffers, x)
        return model.loss(q, buffers, x[start:stop], Labels(*(t[start:stop] for t in y)), weights, stats)

    for _ in range(cfg.inner_steps):
        for start in range(0, x.shape[0], cfg.inner_batch):
            p = sgd(loss_fn, p, (start, start + cfg.inner_batch), cfg.inner_lr, 1,
                    create_graph=not cfg.first_order, trainable=trainable, functional=functional)
    return p


def fused_applies(params: Params, cfg: MetaConfig, trainable: Collection[str] | None = None,
                  step_sizes: StepSizes | None = None) -> bool:
    """Whether MetaConfig(fused=True) runs fewshotgait.engine.fused (else the per-task loop runs): the
    DCNN, full-batch inner steps (not inner_batch), at least one of them; any step sizes and any
    adapted subset."""
    return (cfg.inner_batch is None and (step_sizes is not None or cfg.inner_steps >= 1)
            and fused.supports(params))


class MetaLearner:
    """theta as leaf tensors plus the outer optimiser at beta; `step(tasks)` is one Adam meta-update,
    `step_sum(batches)` one plain gradient step on the query losses summed over all the batches.

    outer "adam": theta <- Adam(theta, grad sum_i L_qry(theta'_i)) per meta-batch; "algorithm1": the
    paper's theta <- theta - beta * grad sum_i L_qry(theta'_i) over every task, no momentum.
    `params` always holds the current values.

    What the inner loop adapts: every parameter at cfg.inner_lr, the names in `trainable`, or
    `step_sizes` (StepSizes). Step sizes are meta-learned with theta (Meta-SGD, LSLR), as leaves f
    whose engine value is `step_size_scale * f` (the gradient chain-ruled through the scale, so a
    method can learn alpha / alpha_0 while the engine sees alpha in the rule's units), or held
    constant with `learn_step_sizes=False` (ANIL's heads-only inner loop).
    """

    def __init__(
        self,
        params: Params,
        buffers: Buffers,
        cfg: MetaConfig,
        meta_lr: float,
        weights: LossWeights = LossWeights(),
        outer: str = "adam",
        *,
        trainable: Collection[str] | None = None,
        step_sizes: StepSizes | None = None,
        step_size_lr: float | None = None,
        step_size_scale: float = 1.0,
        learn_step_sizes: bool = True,
    ) -> None:
        if outer not in ("adam", "algorithm1"):
            raise ValueError(f"outer must be 'adam' or 'algorithm1', got {outer!r}")
        self.params = {k: v.detach().clone().requires_grad_(True) for k, v in params.items()}
        self.buffers = buffers
        self.cfg = cfg
        self.weights = weights
        self.outer = outer
        self.trainable = trainable
        optimizer = torch.optim.Adam if outer == "adam" else torch.optim.SGD
        self.step_size_scale = step_size_scale
        self.fixed_step_sizes = None
        if step_sizes is None or not learn_step_sizes:
            self.step_sizes = None
            if step_sizes is not None:
                check_step_sizes(self.params, step_sizes, trainable)
                self.fixed_step_sizes = step_sizes
            self.optimizer = optimizer(list(self.params.values()), lr=meta_lr)
        else:
            # Meta-learned step sizes (Meta-SGD, LSLR): a second parameter group of the same optimiser,
            # at step_size_lr (default: beta, as Meta-SGD's Algorithm 1 updates (theta, alpha) together).
            check_step_sizes(self.params, step_sizes, trainable)
            self.step_sizes = [{k: v.detach().clone().requires_grad_(True) for k, v in step.items()}
                               for step in _step_size_leaves(step_sizes, next(iter(self.params.values())), False)]
            self.optimizer = optimizer([{"params": list(self.params.values())},
                                        {"params": [v for step in self.step_sizes for v in step.values()],
                                         "lr": meta_lr if step_size_lr is None else step_size_lr}], lr=meta_lr)

    def step(self, tasks: TaskBatch) -> float:
        """One meta-update on one meta-batch; returns the summed query loss before it."""
        return self.step_sum([tasks])

    def step_sum(self, batches, done: Callable[[int], None] | None = None) -> float:
        """One meta-update on the gradient summed over `batches` (an iterable of TaskBatch, computed
        one at a time, so only one is in memory); returns the summed query loss before it."""
        total, summed, summed_lr = 0.0, None, None
        for b, tasks in enumerate(batches):
            if self.fixed_step_sizes is not None:
                value, grads, _ = meta_loss_and_grad(self.params, self.buffers, tasks, self.cfg, self.weights,
                                                     trainable=self.trainable, step_sizes=self.fixed_step_sizes)
            elif self.step_sizes is None:
                value, grads = meta_loss_and_grad(self.params, self.buffers, tasks, self.cfg, self.weights,
                                                  trainable=self.trainable)
            else:
                scale = self.step_size_scale
                sizes = [{k: scale * v.detach() for k, v in step.items()} for step in self.step_sizes]
                value, grads, lr_grads = meta_loss_and_grad(self.params, self.buffers, tasks, self.cfg, self.weights,
                                                            trainable=self.trainable, step_sizes=sizes)
                # d/d f = scale * d/d (scale * f), per batch before the sum (the order the sums always had).
                lr_grads = [{k: scale * g[k] for k in step} for g, step in zip(lr_grads, self.step_sizes)]
                summed_lr = lr_grads if summed_lr is None else [{k: a[k] + g[k] for k in a}
                                                                for a, g in zip(summed_lr, lr_grads)]
            summed = grads if summed is None else {k: summed[k] + grads[k] for k in summed}
            total += float(value)
            if done is not None:
                done(b)
        if summed is None:
            raise ValueError("step_sum needs at least one batch of tasks")
        for k, p in self.params.items():
            p.grad = summed[k].to(p.dtype)  # bf16 under autocast (run.precision); the optimiser keeps fp32
        for step, grads in zip(self.step_sizes or [], summed_lr or []):
            for k, v in step.items():
                v.grad = grads[k].to(v.dtype)
        self.optimizer.step()
        return total

    def state(self) -> Params:
        """Detached copy of the current parameters."""
        return {k: v.detach().clone() for k, v in self.params.items()}

    def step_size_state(self) -> StepSizes | None:
        """Detached copy of the current step sizes (None without learned step sizes)."""
        return None if self.step_sizes is None else [{k: v.detach().clone() for k, v in s.items()}
                                                     for s in self.step_sizes]


def finetune_trajectory(
    params: Params,
    buffers: Buffers,
    x_cal: Tensor,
    y_cal: Labels,
    lr: float,
    steps: int,
    *,
    weights: LossWeights = LossWeights(),
    bn_stats: BNStats = "batch",
    trainable: Collection[str] | None = None,
    step: str = "mean",
    batches: list[list] | None = None,
    step_sizes: dict[str, Tensor] | StepSizes | None = None,
) -> list[Params]:
    """Parameters after 0, 1, ..., steps fine-tuning steps on the calibration set.

    step (method.FineTuning): "mean" one full-batch SGD update on the mean loss; "sum" on the summed
    loss (len(x_cal) times the mean); "minibatch" one epoch of SGD updates, on the mean loss of each
    index array of batches[epoch]. With bn_stats="batch", BatchNorm uses the statistics of the whole
    calibration set at the current parameters (differentiated), also for a mini-batch's loss.
    Index 0 is a detached copy of the input. One run scores every step count (S2 reports 0..4).
    No graph is kept. Names outside `trainable` are the same tensors in every entry.
    step_sizes (fused.step_sizes_at: a dict name -> tensor for every step, or a list indexed by step,
    its last entry repeating), when given, make the update of name k at step j lr * step_sizes_j[k]
    times the gradient (the step rule's scale included) for the names of step_sizes_j only; their names
    must be in `trainable` when it is given.
    """
    if step_sizes is not None:
        check_step_sizes(params, fused.step_size_list(step_sizes), trainable)

    def loss_fn(p: Params, data) -> Tensor:
        x, y = data
        stats = bn_stats
        if isinstance(bn_stats, str) and bn_stats == "batch":
            stats = model.batch_stats_of(p, buffers, x_cal)  # the whole set's, also for a mini-batch
        return model.loss(p, buffers, x, y, weights, stats)

    scale = float(len(x_cal)) if step == "sum" else 1.0
    current = {k: v.detach().clone() for k, v in params.items()}
    trajectory = [current]
    for epoch in range(steps):
        sizes = None
        if step_sizes is not None:  # lr (and the rule's scale) times each name's step size, this step's names only
            sizes = fused.step_sizes_at(step_sizes, epoch)
            sizes = [{k: (lr * (1.0 if step == "minibatch" else scale)) * v for k, v in sizes.items()}]
        if step == "minibatch":
            for idx in batches[epoch]:
                idx = torch.as_tensor(idx, dtype=torch.int64, device=x_cal.device)
                data = (x_cal[idx], Labels(*(t[idx] for t in y_cal)))
                if sizes is not None:
                    current = sgd_steps(loss_fn, current, data, sizes, create_graph=False)
                else:
                    current = sgd(loss_fn, current, data, lr, 1, create_graph=False, trainable=trainable)
        elif sizes is not None:
            current = sgd_steps(loss_fn, current, (x_cal, y_cal), sizes, create_graph=False)
        else:
            current = sgd(loss_fn, current, (x_cal, y_cal), lr * scale, 1, create_graph=False, trainable=trainable)
        trajectory.append(current)
    return trajectory
