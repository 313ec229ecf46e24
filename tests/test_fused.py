"""The folded first-layer path (fewshotgait.engine.fused) against plain autograd on model.py: meta-gradients,
fine-tuning trajectories (padded batches, both BatchNorm modes, frozen layers) and predictions."""
import pytest
import torch
from fast_path import FINETUNE_PATHS, META_GRAD_PATHS, only_fused  # tests/ is on sys.path

from fewshotgait import model
from fewshotgait.engine import fused
from fewshotgait.engine import metagrad as engine
from fewshotgait.engine.metagrad import MetaConfig, TaskBatch
from fewshotgait.training import Calibration, Predictor, PredictorSet, Pretrained, predict_many
from fewshotgait.model import FEATURE_EXTRACTOR_FROZEN, Labels, ModelConfig
from fewshotgait.training import finetune_many, finetune_reference

D64 = torch.float64
SMALL = ModelConfig(window=16, conv_filters=5, kernel_size=5, feature_dim=10, head_hidden=8)
ODD = ModelConfig(channels=3, window=21, conv_filters=6, kernel_size=3, feature_dim=12, head_hidden=7)


def setup(cfg, dtype=D64, seed=0):
    g = torch.Generator().manual_seed(seed)
    params = model.init_params(cfg, g, dtype=dtype)
    r = lambda *s: torch.randn(*s, generator=g, dtype=D64).to(dtype)  # noqa: E731
    params["bn.weight"] = 1 + 0.3 * r(cfg.conv_filters)
    params["bn.bias"] = 0.3 * r(cfg.conv_filters)
    buffers = model.init_buffers(cfg, dtype=dtype)
    buffers.update(input_mean=r(cfg.channels), input_std=0.5 + r(cfg.channels).abs(),
                   bn_mean=r(cfg.conv_filters), bn_var=0.5 + r(cfg.conv_filters).abs())
    return params, buffers, g


def labels(shape, g, dtype, cfg):
    return Labels(torch.randint(0, cfg.n_modes, shape, generator=g), torch.randint(0, cfg.n_phases, shape, generator=g),
                  5 * torch.randn(shape, generator=g, dtype=D64).to(dtype))


def windows(shape, g, dtype, cfg):
    return (1 + 2 * torch.randn(*shape, cfg.channels, cfg.window, generator=g, dtype=D64)).to(dtype)


def assert_grads_close(got, want, rel):
    scale = max(v.abs().max().item() for v in want.values())
    for k in want:
        torch.testing.assert_close(got[k], want[k], rtol=rel, atol=rel * scale, msg=lambda s: f"{k}: {s}")


@pytest.mark.parametrize("cfg", [SMALL, ODD], ids=["small", "odd"])
@pytest.mark.parametrize("first_order", [False, True])
@pytest.mark.parametrize("dtype,rel", [(D64, 1e-10), (torch.float32, 1e-5)])
def test_meta_gradient_equals_the_per_task_loop(cfg, first_order, dtype, rel):
    params, buffers, g = setup(cfg, dtype)
    B, n, m = 3, 9, 11
    tasks = TaskBatch(windows((B, n), g, dtype, cfg), labels((B, n), g, dtype, cfg),
                      windows((B, m), g, dtype, cfg), labels((B, m), g, dtype, cfg))
    want_value, want = engine.meta_loss_and_grad(params, buffers, tasks, MetaConfig(inner_lr=0.1, first_order=first_order))
    cfg_fused = MetaConfig(inner_lr=0.1, first_order=first_order, fused=True)
    assert engine.fused_applies(params, cfg_fused)
    with only_fused(META_GRAD_PATHS):
        value, got = engine.meta_loss_and_grad(params, buffers, tasks, cfg_fused)
    torch.testing.assert_close(value, want_value, rtol=rel, atol=0)
    assert_grads_close(got, want, rel)
    assert torch.equal(got["conv.bias"], torch.zeros_like(got["conv.bias"]))  # BN cancels it exactly


def test_fused_falls_back_where_it_does_not_apply():
    params, _, _ = setup(SMALL)
    # N inner steps and adapted subsets run fused (tests/test_fused_steps.py); a mini-batch inner step,
    # no inner step, and a model the fused path does not know run the per-task loop.
    assert engine.fused_applies(params, MetaConfig(inner_steps=2, fused=True))
    assert engine.fused_applies(params, MetaConfig(fused=True), trainable=["features.weight"])
    assert not engine.fused_applies(params, MetaConfig(inner_batch=2, fused=True))
    assert not engine.fused_applies(params, MetaConfig(inner_steps=0, fused=True))
    assert not engine.fused_applies({**params, "extra.weight": params["conv.bias"]}, MetaConfig(fused=True))


def test_a_fallback_is_counted_and_fails_the_guard(monkeypatch):
    """The guard the comparisons here rely on: a call that falls back counts as the reference path."""
    params, buffers, g = setup(SMALL)
    tasks = TaskBatch(windows((2, 4), g, D64, SMALL), labels((2, 4), g, D64, SMALL),
                      windows((2, 5), g, D64, SMALL), labels((2, 5), g, D64, SMALL))
    with pytest.raises(AssertionError, match="got {'per_task': 1}"):
        with only_fused(META_GRAD_PATHS):
            engine.meta_loss_and_grad(params, buffers, tasks, MetaConfig(inner_batch=2, fused=True))
    calibration = Calibration(windows((6,), g, D64, SMALL), labels((6,), g, D64, SMALL))
    monkeypatch.setattr(fused, "supports", lambda params: False)  # as for a model the fused path does not know
    with pytest.raises(AssertionError, match="got {'reference': 1}"):
        with only_fused(FINETUNE_PATHS):
            finetune_many(Pretrained(params, buffers), [calibration], 1, 0.05)
    with pytest.raises(AssertionError, match="got no call"):
        with only_fused(FINETUNE_PATHS):
            pass


@pytest.mark.parametrize("cfg", [SMALL, ODD], ids=["small", "odd"])
@pytest.mark.parametrize("bn", ["running", "calibration"])
@pytest.mark.parametrize("frozen", [False, True])
def test_finetune_many_equals_one_reference_run_per_set(cfg, bn, frozen):
    params, buffers, g = setup(cfg)
    pretrained = Pretrained(params, buffers)
    sizes = (7, 12, 5)  # different sizes: padded and weighted in one batch
    calibrations = [Calibration(windows((n,), g, D64, cfg), labels((n,), g, D64, cfg)) for n in sizes]
    trainable = [k for k in params if k not in FEATURE_EXTRACTOR_FROZEN] if frozen else None
    with only_fused(FINETUNE_PATHS):
        runs = finetune_many(pretrained, calibrations, 3, 0.05, bn=bn, trainable=trainable)
    x_eval = windows((40,), g, D64, cfg)
    for cal, run in zip(calibrations, runs):
        want = finetune_reference(pretrained, cal, 3, 0.05, bn=bn, trainable=trainable)
        assert len(run) == len(want) == 4
        for got_p, want_p in zip(run, want):
            for k in params:
                torch.testing.assert_close(got_p.params[k], want_p.params[k], rtol=1e-10, atol=1e-12)
            if bn == "calibration":
                for a, b in zip(got_p.bn_stats, want_p.bn_stats):
                    torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)
            else:
                assert got_p.bn_stats == "running"
            if frozen:
                assert all(got_p.params[k] is params[k] for k in FEATURE_EXTRACTOR_FROZEN)
        outs = predict_many(run, x_eval)
        for p, out in zip(want, outs):
            ref = p.reference(x_eval)
            for a, b in zip(out, ref):
                torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-10)


def test_a_predictor_set_folds_once_and_scores_every_window_set_as_a_fresh_fold():
    """The harness folds a trajectory once and scores its calibration set and each evaluation trial
    with it: each window set's outputs must be model.forward's, and bit-identical to folding afresh
    (what predict_many did per call before), so that no record moves."""
    cfg = ODD
    params, buffers, g = setup(cfg, torch.float32)
    pretrained = Pretrained(params, buffers)
    cal = Calibration(windows((9,), g, torch.float32, cfg), labels((9,), g, torch.float32, cfg))
    run = finetune_many(pretrained, [cal], 2, 0.05)[0]
    # A repeated step, and one that the fold cannot take (batch statistics: plain forward).
    predictors = [*run, run[1], Predictor(params, buffers, "batch")]
    scored = PredictorSet(predictors)
    assert len(scored.fast) == len(run)  # the repeat and the batch-statistics predictor are not folded
    for n, chunk in ((7, 8192), (29, 8)):  # several window sets, one folded in chunks
        x = windows((n,), g, torch.float32, cfg)
        got = scored(x, chunk)
        fresh = predict_many(predictors, x, chunk)
        assert len(got) == len(predictors)
        for out, again, p in zip(got, fresh, predictors):
            assert all(torch.equal(a, b) for a, b in zip(out, again))
            for a, b in zip(out, p.reference(x)):
                torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)
        assert all(torch.equal(a, b) for a, b in zip(got[len(run)], got[1]))


def test_predictions_equal_model_forward_in_float32():
    cfg = ModelConfig()
    params, buffers, g = setup(cfg, torch.float32)
    x = windows((300,), g, torch.float32, cfg)
    stats = model.bn_batch_stats(params, buffers, x[:50])
    for bn_stats in ("running", stats):
        p = Predictor(params, buffers, bn_stats)
        assert p.foldable
        got, want = p(x, chunk=128), p.reference(x)
        for a, b in zip(got, want):
            torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)
    transductive = Predictor(params, buffers, "batch")
    assert not transductive.foldable  # batch statistics of the evaluation windows: plain forward


def test_patch_moments_are_the_batchnorm_statistics():
    cfg = ODD
    params, buffers, g = setup(cfg)
    d = fused.Dims(params)
    x = windows((2, 13), g, D64, cfg)
    xt = fused.normalize(x, buffers)
    pbar, sigma = fused.patch_moments(xt, fused.uniform_weights(2, 13, xt), d)
    mean, var = fused.batch_stats(params["conv.weight"], params["conv.bias"], pbar, sigma)
    for b in range(2):
        want_mean, want_var = model.bn_batch_stats(params, buffers, x[b])
        torch.testing.assert_close(mean[b], want_mean, rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(var[b], want_var, rtol=1e-12, atol=1e-12)


def test_band_operator_is_conv_then_transposed_conv():
    cfg = ODD
    params, _, g = setup(cfg)
    d = fused.Dims(params)
    E_in = torch.randn(2, d.F, d.C, d.K, generator=g, dtype=D64)
    E_out = torch.randn(2, d.F, d.C, d.K, generator=g, dtype=D64)
    y = torch.randn(2, d.C, d.k, generator=g, dtype=D64)
    got = fused.apply_band(y.reshape(2, 1, -1), fused.band_operator(E_in, E_out, d), d)
    for b in range(2):
        want = torch.nn.functional.conv_transpose1d(torch.nn.functional.conv1d(y[b:b + 1], E_in[b]), E_out[b])
        torch.testing.assert_close(got[b, 0], want.reshape(-1), rtol=1e-12, atol=1e-12)
