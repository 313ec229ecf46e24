"""Inner loops with step sizes per step and per parameter (Meta-SGD, MAML++'s LSLR, ANIL's heads-only
step): the engine's meta-gradient, including d/d(step size), against a per-task autograd loop written
here from the papers' equations (no engine code), against finite differences, and fine-tuning with
step sizes against plain autograd.

    theta'_{j+1}[k] = theta'_j[k] - a_j[k] * dL_spt(theta'_j)/dtheta'_j[k]   (k adapted at step j)
    objective = sum_i L_qry,i(theta'_N,i)
"""
import pytest
import torch
from fast_path import FINETUNE_PATHS, assert_same_tensors, only_fused  # tests/ is on sys.path

from fewshotgait import model
from fewshotgait.engine import metagrad as engine
from fewshotgait.engine.fused import HEAD_NAMES
from fewshotgait.engine.metagrad import MetaConfig, TaskBatch
from fewshotgait.training import Calibration, FineTuning, Pretrained
from fewshotgait.model import FEATURE_EXTRACTOR_FROZEN, Labels, LossWeights, ModelConfig
from fewshotgait.training import finetune_many, finetune_reference, minibatch_plan

D64 = torch.float64
CFG = ModelConfig(window=16, conv_filters=5, kernel_size=5, feature_dim=10, head_hidden=8)
W = LossWeights(0.5, 0.3, 0.2)


def setup(seed=0, B=3, n=9, m=11):
    g = torch.Generator().manual_seed(seed)
    params = model.init_params(CFG, g, dtype=D64)
    r = lambda *s: torch.randn(*s, generator=g, dtype=D64)  # noqa: E731
    params["bn.weight"] = 1 + 0.3 * r(CFG.conv_filters)
    params["bn.bias"] = 0.3 * r(CFG.conv_filters)
    buffers = model.init_buffers(CFG, dtype=D64)
    buffers.update(input_mean=r(CFG.channels), input_std=0.5 + r(CFG.channels).abs(),
                   bn_mean=r(CFG.conv_filters), bn_var=0.5 + r(CFG.conv_filters).abs())

    def lab(shape):
        return Labels(torch.randint(0, CFG.n_modes, shape, generator=g),
                      torch.randint(0, CFG.n_phases, shape, generator=g), 5 * r(*shape))

    x = lambda k: 1 + 2 * r(B, k, CFG.channels, CFG.window)  # noqa: E731
    return params, buffers, TaskBatch(x(n), lab((B, n)), x(m), lab((B, m))), g


def per_element(params, names, g, scale=0.1):
    return {k: scale * (0.5 + torch.rand(params[k].shape, generator=g, dtype=D64)) for k in names}


def per_layer(names, value):
    return {k: torch.tensor(value, dtype=D64) for k in names}


def reference(params, buffers, tasks, step_sizes, first_order, query_bn, weights=W):
    """The meta-objective and its gradients w.r.t. theta and every step size: a loop over tasks, the
    inner steps by torch.autograd.grad on model.loss, one backward of the summed query losses."""
    theta = {k: v.detach().clone().requires_grad_(True) for k, v in params.items()}
    lrs = [{k: v.detach().clone().requires_grad_(True) for k, v in step.items()} for step in step_sizes]
    total = 0
    for i in range(tasks.x_support.shape[0]):
        xs, xq = tasks.x_support[i], tasks.x_query[i]
        ys, yq = Labels(*(t[i] for t in tasks.y_support)), Labels(*(t[i] for t in tasks.y_query))
        fast = dict(theta)
        for step in lrs:
            names = [k for k in fast if k in step]
            # The partial derivative at the current values: at an alias of each tensor (a tensor adapted
            # at an earlier step depends on one first adapted now, through its inner gradient).
            at = {k: v.view_as(v) if k in step else v for k, v in fast.items()}
            gs = torch.autograd.grad(model.loss(at, buffers, xs, ys, weights, "batch"), [at[k] for k in names],
                                     create_graph=not first_order)
            for k, gk in zip(names, gs):
                fast[k] = fast[k] - step[k] * (gk.detach() if first_order else gk)
        stats = "batch" if query_bn == "own" else model.batch_stats_of(fast, buffers, xs)  # differentiated
        total = total + model.loss(fast, buffers, xq, yq, weights, stats)
    leaves = list(theta.values()) + [v for step in lrs for v in step.values()]
    gs = torch.autograd.grad(total, leaves, allow_unused=True)
    gs = [torch.zeros_like(v) if gk is None else gk for v, gk in zip(leaves, gs)]
    grads = dict(zip(theta, gs[:len(theta)]))
    flat = iter(gs[len(theta):])
    return total.detach(), grads, [{k: next(flat) for k in step} for step in lrs]


def objective(params, buffers, tasks, step_sizes, query_bn):
    """The second-order meta-objective as a number (for finite differences)."""
    return float(reference(params, buffers, tasks, step_sizes, False, query_bn)[0])




def assert_meta_close(got, want, rel=1e-10):
    torch.testing.assert_close(got[0], want[0], rtol=rel, atol=0)
    assert_same_tensors(got[1], want[1], rel)
    assert len(got[2]) == len(want[2])
    for a, b in zip(got[2], want[2]):
        assert_same_tensors(a, b, rel)


SCHEDULES = {
    # Meta-SGD: one step, a step size per element of every parameter.
    "metasgd": lambda p, g: [per_element(p, p, g)],
    # LSLR: three steps, one step size per parameter tensor and step, different per step.
    "lslr": lambda p, g: [per_layer(p, a) for a in (0.12, 0.05, 0.08)],
    # ANIL: two steps of the heads only, per-layer sizes.
    "anil": lambda p, g: [per_layer(HEAD_NAMES, 0.2), per_layer(HEAD_NAMES, 0.1)],
    # Two steps, per element, a different subset at each step.
    "mixed": lambda p, g: [per_element(p, p, g), per_element(p, [k for k in p if k not in FEATURE_EXTRACTOR_FROZEN], g)],
    # The heads, then everything, then the heads: the trunk is first adapted at the second step.
    "late": lambda p, g: [per_layer(HEAD_NAMES, 0.2), per_element(p, p, g), per_layer(HEAD_NAMES, 0.1)],
}


@pytest.mark.parametrize("schedule", list(SCHEDULES))
@pytest.mark.parametrize("first_order", [False, True])
@pytest.mark.parametrize("query_bn", ["own", "support"])
def test_loop_path_equals_the_hand_written_loop(schedule, first_order, query_bn):
    params, buffers, tasks, g = setup()
    sizes = SCHEDULES[schedule](params, g)
    cfg = MetaConfig(inner_lr=123.0, inner_steps=7, first_order=first_order, query_bn=query_bn)  # both ignored
    got = engine.meta_loss_and_grad(params, buffers, tasks, cfg, W, step_sizes=sizes)
    want = reference(params, buffers, tasks, sizes, first_order, query_bn)
    assert_meta_close(got, want)
    # The objective's value does not depend on the order (first order changes only its gradient), and the
    # first-order inner loop builds no graph: a check of the second-order inner steps' values.
    torch.testing.assert_close(got[0], reference(params, buffers, tasks, sizes, True, query_bn)[0], rtol=1e-13, atol=0)
    # The step sizes matter for every parameter's meta-gradient, also the trunk's under ANIL.
    assert all(v.abs().max() > 0 for k, v in got[1].items() if k != "conv.bias")


@pytest.mark.parametrize("schedule", ["mixed", "late"])
@pytest.mark.parametrize("first_order", [False, True])
def test_batched_path_with_step_sizes_equals_the_loop(first_order, schedule):
    params, buffers, tasks, g = setup()
    sizes = SCHEDULES[schedule](params, g)
    cfg = MetaConfig(first_order=first_order, query_bn="support")
    loop = engine.meta_loss_and_grad(params, buffers, tasks, cfg, W, step_sizes=sizes)
    vmapped = engine.meta_loss_and_grad(params, buffers, tasks, MetaConfig(first_order=first_order, query_bn="support",
                                                                           batched=True), W, step_sizes=sizes)
    assert_meta_close(vmapped, loop, 1e-9)


@pytest.mark.parametrize("query_bn", ["own", "support"])
@pytest.mark.parametrize("steps,first_order", [(1, False), (2, False), (1, True)])
def test_step_size_gradients_match_finite_differences(steps, first_order, query_bn):
    """With one inner step the first-order objective's gradient in a is exact for the true objective too
    (the inner gradient at theta does not depend on a); with two it is not, so first order is checked at one."""
    params, buffers, tasks, g = setup(B=2)
    sizes = [per_element(params, params, g, 0.05) for _ in range(steps)]
    _, _, got = engine.meta_loss_and_grad(params, buffers, tasks, MetaConfig(first_order=first_order, query_bn=query_bn),
                                          W, step_sizes=sizes)
    for j in range(steps):
        for name in ("features.weight", "conv.weight", "incline.2.weight", None):
            v = [{k: torch.randn(a.shape, generator=g, dtype=D64) * (name in (None, k)) for k, a in step.items()}
                 if i == j else {k: torch.zeros_like(a) for k, a in step.items()} for i, step in enumerate(sizes)]
            eps = 1e-6
            shift = lambda sign: [{k: a + sign * eps * v[i][k] for k, a in step.items()}  # noqa: E731
                                  for i, step in enumerate(sizes)]
            fd = (objective(params, buffers, tasks, shift(1), query_bn)
                  - objective(params, buffers, tasks, shift(-1), query_bn)) / (2 * eps)
            analytic = sum(float((got[i][k] * v[i][k]).sum()) for i in range(steps) for k in sizes[i])
            assert abs(fd - analytic) < 1e-6 * max(abs(analytic), 1e-3), (j, name, fd, analytic)


@pytest.mark.parametrize("first_order", [False, True])
def test_a_scalar_step_size_everywhere_is_today_s_maml(first_order):
    params, buffers, tasks, _ = setup()
    cfg = MetaConfig(inner_lr=0.07, inner_steps=2, first_order=first_order)
    value, grads = engine.meta_loss_and_grad(params, buffers, tasks, cfg, W)
    sizes = [per_layer(params, 0.07)] * 2
    got = engine.meta_loss_and_grad(params, buffers, tasks, cfg, W, step_sizes=sizes)
    torch.testing.assert_close(got[0], value, rtol=1e-13, atol=0)
    assert_same_tensors(got[1], grads, 1e-12)
    # ANIL's heads-only step is today's `trainable`.
    heads = [k for k in params if k in HEAD_NAMES]
    value, grads = engine.meta_loss_and_grad(params, buffers, tasks, cfg, W, trainable=heads)
    got = engine.meta_loss_and_grad(params, buffers, tasks, cfg, W, trainable=heads,
                                    step_sizes=[per_layer(heads, 0.07)] * 2)
    assert_same_tensors(got[1], grads, 1e-12)


def test_inner_adapt_is_the_hand_written_inner_loop():
    params, buffers, tasks, g = setup(B=1)
    sizes = [per_element(params, params, g), per_layer(HEAD_NAMES, 0.1)]
    x, y = tasks.x_support[0], Labels(*(t[0] for t in tasks.y_support))
    got = engine.inner_adapt(params, buffers, x, y, sizes, W, create_graph=False)
    fast = dict(params)
    for step in sizes:
        theta = {k: v.detach().requires_grad_(k in step) for k, v in fast.items()}
        names = [k for k in theta if k in step]
        gs = torch.autograd.grad(model.loss(theta, buffers, x, y, W), [theta[k] for k in names])
        fast = {**fast, **{k: fast[k] - step[k] * gk for k, gk in zip(names, gs)}}
    assert_same_tensors(got, fast, 1e-12)
    assert all(got[k] is params[k] for k in params if k not in HEAD_NAMES and k not in sizes[0])


def test_bad_step_sizes_are_refused():
    params, buffers, tasks, _ = setup()
    with pytest.raises(KeyError, match="no.such"):
        engine.meta_loss_and_grad(params, buffers, tasks, step_sizes=[{"no.such": torch.tensor(0.1)}])
    with pytest.raises(ValueError, match="outside trainable"):
        engine.meta_loss_and_grad(params, buffers, tasks, trainable=list(HEAD_NAMES),
                                  step_sizes=[per_layer(["conv.weight"], 0.1)])
    with pytest.raises(ValueError, match="inner_batch"):
        engine.meta_loss_and_grad(params, buffers, tasks, MetaConfig(inner_batch=3), step_sizes=[per_layer(params, 0.1)])
    with pytest.raises(ValueError, match="at least one"):
        engine.meta_loss_and_grad(params, buffers, tasks, step_sizes=[])


def test_meta_learner_takes_a_plain_gradient_step_on_the_step_sizes():
    params, buffers, tasks, g = setup()
    sizes = [per_element(params, HEAD_NAMES, g), per_layer(HEAD_NAMES, 0.05)]
    cfg = MetaConfig(query_bn="support")
    learner = engine.MetaLearner(params, buffers, cfg, meta_lr=1e-3, weights=W, outer="algorithm1", step_sizes=sizes,
                                 step_size_lr=1e-2)
    _, grads, lr_grads = reference(params, buffers, tasks, sizes, False, "support")
    learner.step(tasks)
    for step, new, gs in zip(sizes, learner.step_size_state(), lr_grads):
        for k in step:
            torch.testing.assert_close(new[k], step[k] - 1e-2 * gs[k], rtol=1e-10, atol=1e-14)
    torch.testing.assert_close(learner.state()["conv.weight"], params["conv.weight"] - 1e-3 * grads["conv.weight"],
                               rtol=1e-10, atol=1e-14)
    assert all(v.abs().max() > 0 for step in lr_grads for v in step.values())


# ---------------------------------------------------------------------------------------------
# Fine-tuning with step sizes
# ---------------------------------------------------------------------------------------------


def pretrained_and_sets(sizes=(7, 12, 5)):
    params, buffers, _, g = setup()
    sets = []
    for n in sizes:
        x = 1 + 2 * torch.randn(n, CFG.channels, CFG.window, generator=g, dtype=D64)
        sets.append(Calibration(x, Labels(torch.randint(0, CFG.n_modes, (n,), generator=g),
                                          torch.randint(0, CFG.n_phases, (n,), generator=g),
                                          5 * torch.randn(n, generator=g, dtype=D64))))
    return Pretrained(params, buffers), sets, g


def hand_finetune(pre, cal, steps, lr, schedule, bn, step="mean"):
    """theta_{j+1}[k] = theta_j[k] - lr * scale * a_j[k] * grad_k, plain autograd, BN as finetune's."""
    scale = len(cal.x) if step == "sum" else 1.0
    out, p = [dict(pre.params)], dict(pre.params)
    for j in range(steps):
        sizes = schedule if isinstance(schedule, dict) else schedule[min(j, len(schedule) - 1)]
        theta = {k: v.detach().requires_grad_(k in sizes) for k, v in p.items()}
        stats = "running" if bn == "running" else model.batch_stats_of(theta, pre.buffers, cal.x)
        names = [k for k in theta if k in sizes]
        gs = torch.autograd.grad(model.loss(theta, pre.buffers, cal.x, cal.y, W, stats), [theta[k] for k in names])
        p = {**p, **{k: (p[k] - lr * scale * sizes[k] * gk).detach() for k, gk in zip(names, gs)}}
        out.append(p)
    return out


@pytest.mark.parametrize("bn", ["running", "calibration"])
@pytest.mark.parametrize("step", ["mean", "sum", "minibatch"])
@pytest.mark.parametrize("kind", ["dict", "list"])
def test_finetune_with_step_sizes_fused_and_reference_equal_plain_autograd(bn, step, kind):
    pre, sets, g = pretrained_and_sets()
    heads = [k for k in pre.params if k not in FEATURE_EXTRACTOR_FROZEN]
    if kind == "dict":  # per element, every parameter, every step
        schedule = per_element(pre.params, pre.params, g, 1.0)
    else:  # LSLR-like: per layer per step, the last repeating; the second step adapts only the non-frozen
        schedule = [per_layer(pre.params, 1.3), per_element(pre.params, heads, g, 1.0)]
    lr = 0.005 if step == "sum" else 0.05
    ft = FineTuning(step=step, batch_size=1000, bn_stats=bn, weights=W)  # one mini-batch: the mean rule's update
    with only_fused(FINETUNE_PATHS):
        got = finetune_many(pre, sets, 3, lr, ft, step_sizes=schedule)
    for cal, run in zip(sets, got):
        want = hand_finetune(pre, cal, 3, lr, schedule, bn, "sum" if step == "sum" else "mean")
        ref = finetune_reference(pre, cal, 3, lr, ft, step_sizes=schedule)
        for a, b, c in zip(run, want, ref, strict=True):
            for k in pre.params:
                torch.testing.assert_close(a.params[k], b[k], rtol=1e-10, atol=1e-12)
                torch.testing.assert_close(c.params[k], b[k], rtol=1e-10, atol=1e-12)
        if kind == "list":  # every name is in the first step's dict: all moved (the heads-only test checks the others)
            assert all(run[-1].params[k] is not pre.params[k] for k in pre.params)
    if kind == "dict" and step == "mean":  # and step sizes of 1 are the plain lr
        ones = {k: torch.tensor(1.0, dtype=D64) for k in pre.params}
        plain = finetune_many(pre, sets, 2, lr, ft)
        for a_run, b_run in zip(finetune_many(pre, sets, 2, lr, ft, step_sizes=ones), plain):
            for a, b in zip(a_run, b_run):
                for k in pre.params:
                    torch.testing.assert_close(a.params[k], b.params[k], rtol=1e-13, atol=1e-15)


def test_finetune_step_sizes_for_the_heads_leave_the_trunk_as_is():
    pre, sets, g = pretrained_and_sets()
    schedule = per_element(pre.params, HEAD_NAMES, g, 1.0)
    with only_fused(FINETUNE_PATHS):
        got = finetune_many(pre, sets, 2, 0.05, FineTuning(bn_stats="running"), step_sizes=schedule)
    for run in got:
        assert all(p.params[k] is pre.params[k] for p in run for k in pre.params if k not in HEAD_NAMES)
    with pytest.raises(ValueError, match="outside trainable"):
        finetune_many(pre, sets, 2, 0.05, step_sizes=schedule, trainable=["conv.weight"])
    with pytest.raises(KeyError):
        finetune_many(pre, sets, 2, 0.05, step_sizes={"no.such": torch.tensor(1.0)})


def test_fused_finetune_many_is_inner_adapt_for_every_task_at_once():
    """What a method without a query set (Reptile) needs: theta' of many tasks at once. fused_finetune_many
    with the calibration set's statistics ("calibration": the support's batch statistics, as the inner
    loop) and step sizes ends where inner_adapt does, task by task."""
    from fewshotgait.engine import fused

    params, buffers, tasks, g = setup(B=3)
    sizes = [per_element(params, params, g, 1.0), per_layer(params, 0.5)]
    xs = list(tasks.x_support)
    ys = [Labels(*(t[i] for t in tasks.y_support)) for i in range(3)]
    runs = fused.fused_finetune_many(params, buffers, xs, ys, 0.1, 2, bn_stats="calibration", weights=W,
                                     step_sizes=sizes)
    for x, y, run in zip(xs, ys, runs):
        want = engine.inner_adapt(params, buffers, x, y, [{k: 0.1 * v for k, v in s.items()} for s in sizes], W,
                                  create_graph=False)
        assert_same_tensors(run[-1][0], {k: v.detach() for k, v in want.items()}, 1e-10)


@pytest.mark.parametrize("bn", ["running", "calibration"])
def test_minibatch_fine_tuning_with_step_sizes_fused_equals_reference(bn):
    """Several mini-batches per epoch (sets of 7, 12 and 5 windows in batches of 4), a schedule of two
    steps' sizes, the last repeating."""
    pre, sets, g = pretrained_and_sets()
    schedule = [per_element(pre.params, pre.params, g, 1.0), per_layer(HEAD_NAMES, 2.0)]
    ft = FineTuning(step="minibatch", batch_size=4, bn_stats=bn, weights=W, seed=5)
    with only_fused(FINETUNE_PATHS):
        got = finetune_many(pre, sets, 3, 0.05, ft, step_sizes=schedule)
    plans = minibatch_plan(sets, 3, ft)
    for cal, run, plan in zip(sets, got, plans):
        want = finetune_reference(pre, cal, 3, 0.05, ft, batches=plan, step_sizes=schedule)
        for a, b in zip(run, want, strict=True):
            for k in pre.params:
                torch.testing.assert_close(a.params[k], b.params[k], rtol=1e-10, atol=1e-12)
    # the schedule matters: without it the runs differ
    plain = finetune_many(pre, sets, 3, 0.05, ft)
    assert not torch.allclose(plain[0][-1].params["features.weight"], got[0][-1].params["features.weight"])
