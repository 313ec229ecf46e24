"""The MAML engine against independent truths: closed forms on linear regression (through the same
generic code the DCNN uses), finite differences and a hand-written autograd loop on the DCNN, and
agreement of the batched (vmap) and per-task paths."""
import pytest
import torch

from fewshotgait import model
from fewshotgait.bench import naive
from fewshotgait.engine import metagrad as engine
from fewshotgait.engine.metagrad import MetaConfig, TaskBatch
from fewshotgait.model import FEATURE_EXTRACTOR_FROZEN, Labels, LossWeights, ModelConfig

D64 = torch.float64
CFG = ModelConfig(window=16, conv_filters=5, kernel_size=5, feature_dim=10, head_hidden=8)


# ---------------------------------------------------------------------------------------------
# Linear regression: f(x) = x.w, closed forms
# ---------------------------------------------------------------------------------------------


def lin_tasks(B=3, n=6, m=8, d=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    r = lambda *s: torch.randn(*s, generator=g, dtype=D64)  # noqa: E731
    w = {"w": r(d)}
    return w, (r(B, n, d), r(B, n)), (r(B, m, d), r(B, m))


def squared_loss(params, data):
    X, y = data
    return torch.mean((X @ params["w"] - y) ** 2)


def closed_form_maml(w, support, query, a, steps):
    """sum_i L_q(w_i') and sum_i (I - a H_s)^steps grad L_q(w_i'), w' by `steps` GD steps."""
    total, grad = 0.0, torch.zeros_like(w)
    for Xs, ys, Xq, yq in zip(*support, *query):
        n, m, d = len(ys), len(yq), len(w)
        H = 2 / n * Xs.T @ Xs
        A = torch.eye(d, dtype=D64) - a * H
        wp = w
        for _ in range(steps):
            wp = A @ wp + a * 2 / n * Xs.T @ ys
        total += torch.mean((Xq @ wp - yq) ** 2)
        grad += torch.linalg.matrix_power(A, steps) @ (2 / m * Xq.T @ (Xq @ wp - yq))
    return total, grad


def first_order_closed_form(w, support, query, a):
    grad = torch.zeros_like(w)
    for Xs, ys, Xq, yq in zip(*support, *query):
        wp = w - a * 2 / len(ys) * Xs.T @ (Xs @ w - ys)
        grad += 2 / len(yq) * Xq.T @ (Xq @ wp - yq)
    return grad


@pytest.mark.parametrize("batched", [False, True])
@pytest.mark.parametrize("steps", [1, 2])
def test_second_order_equals_closed_form(batched, steps):
    w, support, query = lin_tasks()
    value, grads = engine.maml_grad(squared_loss, w, support, query, lr=0.05, steps=steps, batched=batched)
    want_value, want_grad = closed_form_maml(w["w"], support, query, 0.05, steps)
    # float64 against its closed form: 4e-16 relative measured, every entry of the gradient 0.5 or more.
    torch.testing.assert_close(value, want_value, rtol=1e-14, atol=0)
    torch.testing.assert_close(grads["w"], want_grad, rtol=1e-14, atol=0)


@pytest.mark.parametrize("batched", [False, True])
def test_first_order_drops_the_hessian_term(batched):
    w, support, query = lin_tasks()
    _, fo = engine.maml_grad(squared_loss, w, support, query, lr=0.05, steps=1, first_order=True, batched=batched)
    _, so = engine.maml_grad(squared_loss, w, support, query, lr=0.05, steps=1, batched=batched)
    torch.testing.assert_close(fo["w"], first_order_closed_form(w["w"], support, query, 0.05), rtol=1e-14, atol=0)
    assert (fo["w"] - so["w"]).abs().max() > 1e-2 * so["w"].abs().max()  # H_s != 0 here


@pytest.mark.parametrize("batched", [False, True])
def test_first_order_equals_second_order_when_support_hessian_vanishes(batched):
    # Support loss linear in w (Hessian 0), query loss quadratic (its gradient depends on w'):
    # then (I - a H_s) = I and both orders give grad L_q(w') exactly, with w' = w - a X_s^T y_s / n.
    w, (Xs, ys), (Xq, yq) = lin_tasks()
    B = len(ys)

    def mixed_loss(params, data):
        X, y, quadratic = data
        pred = X @ params["w"]
        return quadratic * torch.mean((pred - y) ** 2) + (1 - quadratic) * torch.mean(pred * y)

    support, query = (Xs, ys, torch.zeros(B, dtype=D64)), (Xq, yq, torch.ones(B, dtype=D64))
    a = 0.3
    _, fo = engine.maml_grad(mixed_loss, w, support, query, lr=a, steps=1, first_order=True, batched=batched)
    _, so = engine.maml_grad(mixed_loss, w, support, query, lr=a, steps=1, batched=batched)
    want = sum(
        2 / len(yq[i]) * Xq[i].T @ (Xq[i] @ (w["w"] - a * Xs[i].T @ ys[i] / len(ys[i])) - yq[i]) for i in range(B)
    )
    torch.testing.assert_close(so["w"], want, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(fo["w"], want, rtol=1e-12, atol=1e-12)
    # And with inner lr 0 on the quadratic loss both are the plain query gradient.
    _, fo0 = engine.maml_grad(squared_loss, w, (Xs, ys), (Xq, yq), lr=0.0, steps=1, first_order=True)
    _, so0 = engine.maml_grad(squared_loss, w, (Xs, ys), (Xq, yq), lr=0.0, steps=1)
    torch.testing.assert_close(fo0["w"], so0["w"], rtol=1e-12, atol=1e-12)


# ---------------------------------------------------------------------------------------------
# The DCNN
# ---------------------------------------------------------------------------------------------


def dcnn(dtype=D64, seed=0):
    params = model.init_params(CFG, torch.Generator().manual_seed(seed), dtype=dtype)
    g = torch.Generator().manual_seed(seed + 100)
    # Non-trivial BN affine so its gradient paths are exercised.
    params["bn.weight"] = 1 + 0.3 * torch.randn(CFG.conv_filters, generator=g, dtype=D64).to(dtype)
    params["bn.bias"] = 0.3 * torch.randn(CFG.conv_filters, generator=g, dtype=D64).to(dtype)
    return params, model.init_buffers(CFG, dtype=dtype)


def labels(shape, g, dtype):
    return Labels(
        torch.randint(0, CFG.n_modes, shape, generator=g),
        torch.randint(0, CFG.n_phases, shape, generator=g),
        torch.randn(shape, generator=g, dtype=D64).to(dtype) * 5,
    )


def dcnn_tasks(B=4, n=10, m=12, dtype=D64, seed=1):
    g = torch.Generator().manual_seed(seed)
    x = lambda k: (torch.randn(B, k, CFG.channels, CFG.window, generator=g, dtype=D64) * 2).to(dtype)  # noqa: E731
    return TaskBatch(x(n), labels((B, n), g, dtype), x(m), labels((B, m), g, dtype))


def task(tasks, i):
    return TaskBatch(*(torch.utils._pytree.tree_map(lambda t: t[i], f) for f in tasks))


def meta_objective(params, buffers, tasks, a):
    """sum_i L_q(theta - a grad L_s(theta)) as a number, for finite differences."""
    total = 0.0
    for i in range(tasks.x_support.shape[0]):
        t = task(tasks, i)
        theta = {k: v.detach().clone().requires_grad_(True) for k, v in params.items()}
        gs = torch.autograd.grad(model.loss(theta, buffers, t.x_support, t.y_support), list(theta.values()))
        fast = {k: v.detach() - a * g for (k, v), g in zip(theta.items(), gs)}
        total += model.loss(fast, buffers, t.x_query, t.y_query).item()
    return total


def assert_grads_close(got, want, rel):
    scale = max(v.abs().max().item() for v in want.values())
    for k in want:
        torch.testing.assert_close(got[k], want[k], rtol=rel, atol=rel * scale, msg=lambda s: f"{k}: {s}")


@pytest.mark.parametrize("first_order", [False, True])
@pytest.mark.parametrize("dtype,rel", [(torch.float32, 1e-5), (D64, 1e-9)])
def test_batched_equals_per_task_loop(first_order, dtype, rel):
    params, buffers = dcnn(dtype)
    tasks = dcnn_tasks(dtype=dtype)
    res = {}
    for batched in (False, True):
        cfg = MetaConfig(inner_lr=0.1, inner_steps=2, first_order=first_order, batched=batched)
        res[batched] = engine.meta_loss_and_grad(params, buffers, tasks, cfg)
    torch.testing.assert_close(res[True][0], res[False][0], rtol=rel, atol=0)
    assert_grads_close(res[True][1], res[False][1], rel)
    if dtype == D64:  # BN over batch statistics cancels the conv bias: its true gradient is 0
        for _, g in res.values():
            assert g["conv.bias"].abs().max() < 1e-12


@pytest.mark.parametrize("batched", [False, True])
def test_second_order_matches_independent_loop_and_finite_differences(batched):
    params, buffers = dcnn()
    tasks = dcnn_tasks(B=2)
    a = 0.1
    value, grads = engine.meta_loss_and_grad(params, buffers, tasks, MetaConfig(inner_lr=a, batched=batched))
    want_value, want = naive.loop_meta_grad(params, buffers, tasks, a, first_order=False)  # no engine code
    torch.testing.assert_close(value, want_value, rtol=1e-12, atol=0)
    assert_grads_close(grads, want, 1e-10)
    # Central differences of the meta-objective along random directions (all parameters, and the
    # conv weights alone, where torch.nn BatchNorm under vmap goes wrong).
    g = torch.Generator().manual_seed(7)
    for only in (None, "conv.weight"):
        v = {k: torch.randn(p.shape, generator=g, dtype=D64) * (only in (None, k)) for k, p in params.items()}
        eps = 1e-5
        plus = meta_objective({k: params[k] + eps * v[k] for k in params}, buffers, tasks, a)
        minus = meta_objective({k: params[k] - eps * v[k] for k in params}, buffers, tasks, a)
        fd = (plus - minus) / (2 * eps)
        analytic = sum((grads[k] * v[k]).sum() for k in params).item()
        assert abs(fd - analytic) < 1e-6 * abs(analytic)
    # The Hessian term matters here, so the checks above discriminate the two orders.
    _, fo = engine.meta_loss_and_grad(params, buffers, tasks, MetaConfig(inner_lr=a, first_order=True))
    assert (fo["conv.weight"] - grads["conv.weight"]).abs().max() > 1e-3 * grads["conv.weight"].abs().max()


@pytest.mark.parametrize("first_order", [False, True])
def test_several_inner_steps_match_the_naive_loop(first_order):
    params, buffers = dcnn()
    tasks = dcnn_tasks(B=2)
    cfg = MetaConfig(inner_lr=0.1, inner_steps=3, first_order=first_order)
    value, grads = engine.meta_loss_and_grad(params, buffers, tasks, cfg)
    want_value, want = naive.loop_meta_grad(params, buffers, tasks, 0.1, first_order, steps=3)
    torch.testing.assert_close(value, want_value, rtol=1e-12, atol=0)
    assert_grads_close(grads, want, 1e-10)
    # Three steps are not one: the comparison sees the inner loop.
    _, one = naive.loop_meta_grad(params, buffers, tasks, 0.1, first_order, steps=1)
    assert (one["conv.weight"] - want["conv.weight"]).abs().max() > 1e-3 * want["conv.weight"].abs().max()


def test_adapt_composes_with_plain_autograd():
    # learn2learn reading: adapt leaf params, backward the query loss.
    params, buffers = dcnn()
    tasks = dcnn_tasks(B=1)
    t = task(tasks, 0)
    for first_order in (False, True):
        theta = {k: v.clone().requires_grad_(True) for k, v in params.items()}
        adapted = engine.adapt(theta, buffers, t.x_support, t.y_support, 0.1, 2, create_graph=not first_order)
        model.loss(adapted, buffers, t.x_query, t.y_query).backward()
        cfg = MetaConfig(inner_lr=0.1, inner_steps=2, first_order=first_order)
        _, want = engine.meta_loss_and_grad(params, buffers, tasks, cfg)
        assert_grads_close({k: v.grad for k, v in theta.items()}, want, 1e-10)


def test_nothing_mutates_its_inputs():
    params, buffers = dcnn()
    tasks = dcnn_tasks(B=2)
    t = task(tasks, 0)
    before = {k: v.clone() for k, v in params.items()}
    ids = {k: id(v) for k, v in params.items()}
    engine.adapt(params, buffers, t.x_support, t.y_support, 0.1, 2, create_graph=True)
    engine.adapt(params, buffers, t.x_support, t.y_support, 0.1, 2, create_graph=False)
    for batched in (False, True):
        engine.meta_loss_and_grad(params, buffers, tasks, MetaConfig(inner_lr=0.1, batched=batched))
    engine.finetune_trajectory(params, buffers, t.x_support, t.y_support, 0.1, 3)
    engine.MetaLearner(params, buffers, MetaConfig(), meta_lr=1e-2).step(tasks)
    assert {k: id(v) for k, v in params.items()} == ids
    assert all(torch.equal(params[k], before[k]) for k in params)


def test_finetune_trajectory():
    params, buffers = dcnn()
    t = task(dcnn_tasks(B=1), 0)
    x, y, lr = t.x_support, t.y_support, 0.05
    (only,) = engine.finetune_trajectory(params, buffers, x, y, lr, 0)
    assert all(torch.equal(only[k], params[k]) for k in params)

    heads = [k for k in params if k not in FEATURE_EXTRACTOR_FROZEN]
    traj = engine.finetune_trajectory(params, buffers, x, y, lr, 3, trainable=heads)
    assert len(traj) == 4
    for step in traj:
        assert not any(v.requires_grad for v in step.values())
        assert all(torch.equal(step[k], params[k]) for k in FEATURE_EXTRACTOR_FROZEN)
    assert all(not torch.equal(traj[3][k], params[k]) for k in heads)
    # Each step is one SGD step on the heads, checked against plain autograd.
    for prev, nxt in zip(traj, traj[1:]):
        theta = {k: v.clone().requires_grad_(k in heads) for k, v in prev.items()}
        gs = torch.autograd.grad(model.loss(theta, buffers, x, y), [theta[k] for k in heads])
        for k, g in zip(heads, gs):
            torch.testing.assert_close(nxt[k], prev[k] - lr * g, rtol=1e-12, atol=1e-14)
    with pytest.raises(KeyError):
        engine.finetune_trajectory(params, buffers, x, y, lr, 1, trainable=["no.such"])


def test_meta_learner_reduces_the_meta_loss():
    params, buffers = dcnn(torch.float32)
    tasks = dcnn_tasks(dtype=torch.float32)
    for batched in (False, True):
        learner = engine.MetaLearner(params, buffers, MetaConfig(inner_lr=0.05, batched=batched), meta_lr=3e-3)
        losses = [learner.step(tasks) for _ in range(8)]
        assert losses[-1] < losses[0]
        assert not torch.equal(learner.state()["features.weight"], params["features.weight"])
