"""ANIL, Meta-SGD, MAML-LSLR and Reptile against their papers' update rules, in float64.

For each, one meta-epoch of the method's own training code (fewshotgait.learners, what `pretrain`
runs) is compared with the same meta-update written here as a plain per-task autograd loop from the
paper's equations, without fewshotgait.engine: the same initial parameters, the same task draws
(training.task_batch / training.support_ends with the same seeded generator), then

- Meta-SGD (Li et al. 2017, Alg. 1): theta' = theta - alpha o grad L_spt(theta), (theta, alpha) <-
  (theta, alpha) - beta grad_(theta, alpha) sum_i L_qry_i(theta'_i); checks alpha's gradient;
- MAML-LSLR (Antoniou et al. 2019): theta_{j+1} = theta_j - alpha_j[layer] grad L_spt(theta_j), N
  steps, one alpha per tensor and step; checks each step's step-size gradient;
- ANIL (Raghu et al. 2020): the inner step moves the heads only, the outer step every parameter;
- Reptile (Nichol et al. 2018, Alg. 2): k SGD steps per task, phi <- phi + eps mean_i(W_i - phi),
  eps annealed linearly from 1 to 0; checks (W_i - phi) and the update.
"""
from __future__ import annotations

import numpy as np
import pytest
import torch

from fewshotgait import model
from fewshotgait import training
from fewshotgait.data.windows import WindowedData
from fewshotgait.training import PretrainContext
from fewshotgait.model import HEADS, Labels, LossWeights, ModelConfig
from fewshotgait.training import task_batch
from fewshotgait_methods.anil import ANILSettings
from fewshotgait_methods.metasgd import MetaSGDSettings

CFG = ModelConfig(window=20, conv_filters=3, kernel_size=3, feature_dim=6, head_hidden=4)
SEED = 11
WEIGHTS = LossWeights()


@pytest.fixture(autouse=True)
def float64_models(monkeypatch):
    """The training code creates float32 parameters; here every parameter is float64."""
    init = model.init_params
    monkeypatch.setattr(model, "init_params", lambda cfg, gen, **kw: init(cfg, gen, **{**kw, "dtype": torch.float64}))


@pytest.fixture
def context(tiny_dataset):
    data = WindowedData(tiny_dataset, CFG.window)
    data.signals, data.incline = data.signals.double(), data.incline.double()  # float64 windows
    mean, std = data.channel_stats(data.tasks)
    buffers = {**model.init_buffers(CFG, dtype=torch.float64), "input_mean": mean.double(), "input_std": std.double()}

    def make(settings) -> PretrainContext:
        return PretrainContext(data, data.tasks, CFG, buffers, settings, SEED)

    return make


@pytest.fixture
def fused_path():
    """Asserts that the method's meta-gradients ran on the fused engine (what `fused = true`, the
    default, runs), so the references check that path and a silent fall-back to the loop fails."""
    from fewshotgait.engine.metagrad import META_GRAD_PATHS

    before = dict(META_GRAD_PATHS)
    yield
    assert META_GRAD_PATHS["fused"] > before.get("fused", 0)
    assert META_GRAD_PATHS["per_task"] == before.get("per_task", 0)


def meta_settings(**changes) -> MetaSGDSettings:
    # 9 tasks in meta-batches of 5: two batches whose gradients the "algorithm1" outer rule sums.
    return MetaSGDSettings(**{"meta_epochs": 1, "meta_batch": 5, "n_support": 6, "n_query": 5, "inner_lr": 0.02,
                              "meta_lr": 0.3, "inner_step": "sum", "bn_stat_windows": 200, **changes})


def initial_params() -> dict:
    return model.init_params(CFG, torch.Generator().manual_seed(SEED))


def draws(ctx: PretrainContext, s: dict) -> list:
    """The meta-epoch's task batches as meta_train draws them ("algorithm1": tasks in order)."""
    rng = np.random.default_rng(SEED)
    b = s.meta_batch
    return [task_batch(ctx.data, ctx.tasks[i:i + b], s.n_support, s.n_query, rng, s.support)
            for i in range(0, len(ctx.tasks), b)]


def support_loss(p, buffers, x, y):
    return model.loss(p, buffers, x, y, WEIGHTS, "batch")  # BatchNorm with the support's own statistics


def query_loss(p, buffers, xs, xq, yq):
    # maml.query_bn = "support": the query normalised with the support's statistics at theta'.
    return model.loss(p, buffers, xq, yq, WEIGHTS, model.batch_stats_of(p, buffers, xs))


def task(batch, i):
    return (batch.x_support[i], Labels(*(t[i] for t in batch.y_support)), batch.x_query[i],
            Labels(*(t[i] for t in batch.y_query)))


def reference_meta_gradient(ctx, s, step_sizes, adapted_names=None):
    """sum over every task of L_qry(theta'), theta' after len(step_sizes) steps theta_{j+1}[k] =
    theta_j[k] - (n_support * step_sizes[j][k]) * dL_spt/dtheta_j[k] ("sum" rule: the summed loss is
    n times the mean), differentiated in theta and in the step sizes (per-rule units)."""
    theta = {k: v.clone().requires_grad_(True) for k, v in initial_params().items()}
    sizes = [{k: v.clone().requires_grad_(True) for k, v in step.items()} for step in step_sizes]
    total = 0.0
    for batch in draws(ctx, s):
        for i in range(batch.x_support.shape[0]):
            xs, ys, xq, yq = task(batch, i)
            p = dict(theta)
            for step in sizes:
                names = [k for k in p if k in step and (adapted_names is None or k in adapted_names)]
                g = torch.autograd.grad(support_loss(p, ctx.buffers, xs, ys), [p[k] for k in names], create_graph=True)
                p = {**p, **{k: p[k] - s.n_support * step[k] * gk for k, gk in zip(names, g)}}
            total = total + query_loss(p, ctx.buffers, xs, xq, yq)
    leaves = list(theta.values()) + [v for step in sizes for v in step.values()]
    grads = torch.autograd.grad(total, leaves, allow_unused=True)
    g_theta = {k: (g if g is not None else torch.zeros_like(theta[k])) for k, g in zip(theta, grads)}
    flat = iter(grads[len(theta):])
    return g_theta, [{k: next(flat) for k in step} for step in sizes]


def stored_sizes(pretrained):
    return training.step_sizes_of(pretrained)


@pytest.mark.parametrize("as_", ["multiples", "values"])
def test_metasgd_step_size_gradient_matches_the_papers_rule(context, fused_path, as_):
    s = meta_settings(step_sizes_as=as_)
    ctx = context(s)
    got = training.meta_train(ctx, step_sizes="parameter", step_sizes_as=s.step_sizes_as)
    alpha0 = s.inner_lr
    start = [{k: torch.full_like(v, alpha0) for k, v in initial_params().items()}]  # alpha: parameter-shaped
    g_theta, g_alpha = reference_meta_gradient(ctx, s, start)
    beta = s.meta_lr
    # The outer rule ("algorithm1"): one plain gradient step at beta on the summed query loss. On
    # alpha itself ("values"), or on alpha / alpha_0 ("multiples": d/d(alpha/alpha_0) = alpha_0 d/d alpha).
    scale = alpha0 ** 2 if as_ == "multiples" else 1.0
    for k, v in initial_params().items():
        torch.testing.assert_close(got.params[k], v - beta * g_theta[k], rtol=1e-9, atol=1e-12)
        want = alpha0 - beta * scale * g_alpha[0][k]
        torch.testing.assert_close(stored_sizes(got)[0][k], want, rtol=1e-9, atol=1e-14)
    moved = torch.cat([(stored_sizes(got)[0][k] - alpha0).reshape(-1) for k in g_alpha[0]])
    assert moved.abs().max() > 1e-9  # the step sizes did learn: the comparison is not of constants


def test_lslr_per_step_step_size_gradients_match_the_papers_rule(context, fused_path):
    s = meta_settings(inner_steps=3, step_sizes_as="values")
    ctx = context(s)
    got = training.meta_train(ctx, step_sizes="layer", step_sizes_as=s.step_sizes_as)
    alpha0, beta = s.inner_lr, s.meta_lr
    start = [{k: torch.tensor(alpha0, dtype=torch.float64) for k in initial_params()} for _ in range(3)]
    g_theta, g_alpha = reference_meta_gradient(ctx, s, start)
    learned = stored_sizes(got)
    assert len(learned) == 3 and all(v.dim() == 0 for step in learned for v in step.values())  # per layer, per step
    for j in range(3):
        for k in g_alpha[j]:
            torch.testing.assert_close(learned[j][k], alpha0 - beta * g_alpha[j][k], rtol=1e-9, atol=1e-14)
    # The steps learn different sizes (the gradients differ by step), so step j's are really step j's.
    assert not torch.allclose(g_alpha[0]["conv.weight"], g_alpha[2]["conv.weight"])
    for k, v in initial_params().items():
        torch.testing.assert_close(got.params[k], v - beta * g_theta[k], rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("inner_params", training.INNER_PARAMS)
def test_anil_meta_gradient_with_the_trunk_fixed_in_the_inner_loop(context, fused_path, inner_params):
    meta = {k: v for k, v in meta_settings(inner_steps=2).to_dict().items() if k != "step_sizes_as"}
    s = ANILSettings(**{**meta, "inner_params": inner_params})
    ctx = context(s)
    got = training.meta_train(ctx, inner_params=inner_params)
    heads = ([k for k in initial_params() if k.split(".")[0] in HEADS] if inner_params == "heads"
             else [k for k in initial_params() if not k.startswith(("conv.", "bn."))])
    start = [{k: torch.tensor(s.inner_lr, dtype=torch.float64) for k in initial_params()}] * 2
    g_theta, _ = reference_meta_gradient(ctx, s, start, adapted_names=set(heads))
    for k, v in initial_params().items():
        torch.testing.assert_close(got.params[k], v - s.meta_lr * g_theta[k], rtol=1e-9, atol=1e-12)
    # The trunk is meta-learned (the outer step moves it) though the inner loop never adapts it, and
    # the meta-gradient differs from MAML's, whose inner loop moves the trunk too.
    assert g_theta["conv.weight"].abs().max() > 0
    g_maml, _ = reference_meta_gradient(ctx, s, start)
    assert not torch.allclose(g_maml["conv.weight"], g_theta["conv.weight"])


def reptile_settings(**changes) -> training.ReptileSettings:
    return training.ReptileSettings(**{"meta_epochs": 2, "meta_batch": 5, "n_support": 6, "inner_steps": 3,
                                       "inner_lr": 0.02, "inner_step": "sum", "bn_stat_windows": 200, **changes})


def test_reptile_direction_and_update_match_the_papers_rule(context):
    s = reptile_settings()
    ctx = context(s)
    got = training.reptile_pretrain(ctx)
    # The paper's Algorithm 2 by hand, with the draws in the order reptile_pretrain makes them.
    rng = np.random.default_rng(SEED)
    phi = initial_params()
    chunks = -(-len(ctx.tasks) // s.meta_batch)
    total, update, directions = s.meta_epochs * chunks, 0, []
    for _ in range(s.meta_epochs):
        order = rng.permutation(len(ctx.tasks))
        for b in range(chunks):
            tasks = [ctx.tasks[i] for i in order[b * s.meta_batch:(b + 1) * s.meta_batch]]
            supports = [training.support_ends(t, CFG.window, s.n_support, "contiguous", rng) for t in tasks]
            rng.integers(2**31)  # the mini-batch order's seed (unused by the full-batch rule)
            adapted = []
            for ends in supports:
                x, y = ctx.data.inputs(ends), Labels(*ctx.data.labels(ends))
                w = {k: v.clone().requires_grad_(True) for k, v in phi.items()}
                for _ in range(s.inner_steps):  # k SGD steps on the summed support loss
                    g = torch.autograd.grad(support_loss(w, ctx.buffers, x, y), list(w.values()))
                    w = {k: (v - s.inner_lr * len(ends) * gk).detach().requires_grad_(True)
                         for (k, v), gk in zip(w.items(), g)}
                adapted.append({k: v.detach() for k, v in w.items()})
            eps = 1.0 - update / total  # linear from the paper's 1 to its 0
            direction = {k: torch.stack([a[k] - phi[k] for a in adapted]).mean(0) for k in phi}
            directions.append(direction)
            # training.reptile_update is what reptile_pretrain applies: the direction and the step.
            torch.testing.assert_close(training.reptile_update(phi, adapted, eps),
                                       {k: phi[k] + eps * direction[k] for k in phi}, rtol=0, atol=0)
            phi = {k: phi[k] + eps * direction[k] for k in phi}
            update += 1
    # reptile_pretrain's inner steps run on the fused engine (training.finetune_many), which agrees
    # with plain autograd to ~1e-8 in float64 on these consecutive, highly correlated windows (its
    # BatchNorm statistics come from folded moments); a wrong rule (epsilon, the mean, k, the step
    # rule's scale) moves the result by orders of magnitude more.
    for k in phi:
        torch.testing.assert_close(got.params[k], phi[k], rtol=1e-6, atol=1e-8)
    assert all(d["conv.weight"].abs().max() > 0 for d in directions)
    assert training.reptile_epsilon(s, 0, total) == 1.0 and training.reptile_epsilon(s, total, total) == 0.0


def test_learned_step_sizes_are_what_fine_tuning_uses(context):
    """Fine-tuning step k uses inner step k's learned sizes times the lr scale, the last repeating."""
    s = meta_settings(inner_steps=2, step_sizes_as="values")
    ctx = context(s)
    pretrained = training.meta_train(ctx, step_sizes="layer", step_sizes_as=s.step_sizes_as)
    from fewshotgait.training import Calibration, FineTuning

    ends = ctx.tasks[0].window_ends(CFG.window)[:8]
    cal = Calibration(ctx.data.inputs(ends), Labels(*ctx.data.labels(ends)))
    run = training.finetune_learned(pretrained, [cal], 3, 0.5, FineTuning(step="sum", bn_stats="calibration"))[0]
    learned = training.step_sizes_of(pretrained)
    p = {k: v.clone() for k, v in pretrained.params.items()}
    clean = training.without_step_sizes(pretrained).buffers
    for step in range(3):
        sizes = learned[min(step, 1)]
        w = {k: v.clone().requires_grad_(True) for k, v in p.items()}
        g = torch.autograd.grad(support_loss(w, clean, cal.x, cal.y), list(w.values()))
        p = {k: v - 0.5 * len(ends) * sizes[k] * gk for (k, v), gk in zip(p.items(), g)}
        for k in p:
            # The fused fine-tuning's float64 agreement on these windows (see the Reptile test).
            torch.testing.assert_close(run[step + 1].params[k], p[k], rtol=1e-6, atol=1e-9)
    assert not any(k.startswith("step_size/") for k in run[0].buffers)
