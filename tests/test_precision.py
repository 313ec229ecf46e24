"""run.precision = "bf16": matrix products under CPU autocast, everything kept stateful stays fp32.

The truth each check compares against is the same computation in float32 (and, for the
meta-gradient, the float64 value): bf16 must be close to it, and must differ from it (otherwise
the bf16 path was not taken at all).
"""
from __future__ import annotations

import pytest
import torch
from fast_path import FINETUNE_PATHS, META_GRAD_PATHS, only_fused  # tests/ is on sys.path
from test_harness import harness_for  # tests/ is on sys.path (pytest rootdir-relative import)

from fewshotgait import model
from fewshotgait.bench.naive import grad_diff
from fewshotgait.bench.micro import random_labels, random_windows
from fewshotgait.engine import metagrad as engine
from fewshotgait.engine import precision
from fewshotgait.errors import ConfigError
from fewshotgait.config import resolve
from fewshotgait.harness.registry import discover
from fewshotgait.training import Pretrained, predict_many
from fewshotgait.model import ModelConfig
from fewshotgait.training import finetune_many

CFG = ModelConfig(window=40, conv_filters=8, kernel_size=5, feature_dim=16, head_hidden=8)


def task_batch(g, B=4, n=20, m=30):
    return engine.TaskBatch(random_windows((B, n), g, CFG), random_labels((B, n), g, CFG),
                            random_windows((B, m), g, CFG), random_labels((B, m), g, CFG))


@pytest.mark.parametrize("first_order", [False, True])
def test_bf16_meta_gradient_is_close_to_fp64_and_not_fp32_exact(first_order):
    g = torch.Generator().manual_seed(3)
    params, buffers = model.init_params(CFG, g), model.init_buffers(CFG)
    tasks = task_batch(g)
    meta = engine.MetaConfig(inner_lr=0.01, first_order=first_order, fused=True)
    d64 = lambda t: t.double() if t.is_floating_point() else t  # noqa: E731
    with only_fused(META_GRAD_PATHS):
        exact = engine.meta_loss_and_grad({k: d64(v) for k, v in params.items()},
                                          {k: d64(v) for k, v in buffers.items()},
                                          engine.TaskBatch(*(torch.utils._pytree.tree_map(d64, f) for f in tasks)),
                                          meta)[1]
        fp32 = engine.meta_loss_and_grad(params, buffers, tasks, meta)[1]
        with precision.scope("bf16"):
            bf16 = engine.meta_loss_and_grad(params, buffers, tasks, meta)[1]
    assert grad_diff(fp32, exact) < 1e-4
    # bfloat16 has an 8-bit mantissa (relative step 2^-8 = 0.4%): errors of a few % at most.
    assert 1e-4 < grad_diff(bf16, exact) < 0.05


def test_bf16_training_keeps_parameters_and_optimiser_in_fp32():
    g = torch.Generator().manual_seed(4)
    learner = engine.MetaLearner(model.init_params(CFG, g), model.init_buffers(CFG),
                                 engine.MetaConfig(inner_lr=0.01, fused=True), meta_lr=1e-3)
    before = learner.state()
    with precision.scope("bf16"):
        learner.step(task_batch(g))
    after = learner.state()
    assert all(v.dtype == torch.float32 for v in after.values())
    assert all(s.dtype == torch.float32 for state in learner.optimizer.state.values() for s in state.values()
               if torch.is_tensor(s) and s.is_floating_point())
    assert any(not torch.equal(before[k], after[k]) for k in before)


@pytest.mark.parametrize("bn", ["running", "calibration"])
def test_bf16_finetune_and_predictions_match_fp32_closely(bn):
    from fewshotgait.training import Calibration

    g = torch.Generator().manual_seed(5)
    params, buffers = model.init_params(CFG, g), model.init_buffers(CFG)
    pretrained = Pretrained(params, buffers)
    calibrations = [Calibration(random_windows((60,), g, CFG), random_labels((60,), g, CFG)) for _ in range(3)]
    x = random_windows((200,), g, CFG)

    def outputs():
        with only_fused(FINETUNE_PATHS):
            runs = finetune_many(pretrained, calibrations, 3, 0.05, bn=bn)
        return [predict_many(run, x) for run in runs]

    fp32 = outputs()
    with precision.scope("bf16"):
        bf16 = outputs()
    for run32, run16 in zip(fp32, bf16):
        for o32, o16 in zip(run32, run16):
            for a, b in zip(o32, o16):
                assert b.dtype == torch.float32  # metrics always get float32
                scale = float(a.abs().max())
                err = float((a - b).abs().max())
                assert 0 < err < 0.03 * scale + 1e-3


def test_bf16_run_records_match_fp32_records_closely(tmp_path, harness_dataset):
    settings = ["run.methods=['tl','de']", "run.folds=['S01']", "run.repeats=1"]
    fp32, folder32 = harness_for(tmp_path, harness_dataset, settings, "fp32")
    bf16, folder16 = harness_for(tmp_path, harness_dataset, settings + ["run.precision=bf16"], "bf16")
    method = fp32.method_of("tl")
    # Different artifacts: a bf16 pre-training is not an fp32 one.
    assert fp32.pretrain_key(method, fp32.folds[0])[0] != bf16.pretrain_key(method, bf16.folds[0])[0]
    # The same pre-trained model, adapted and scored in each precision.
    pretrained = fp32.pretrained(method, fp32.folds[0])
    r32 = fp32.evaluate_cell(method, "tl", pretrained, fp32.folds[0], 0)
    r16 = bf16.evaluate_cell(method, "tl", pretrained, bf16.folds[0], 0)
    assert [(r["task"], r["steps"], r["calibration_seconds"]) for r in r32] == \
           [(r["task"], r["steps"], r["calibration_seconds"]) for r in r16]
    for a, b in zip(r32, r16):
        assert abs(a["metrics"]["phase_accuracy"] - b["metrics"]["phase_accuracy"]) <= 0.03
        assert abs(a["metrics"]["incline_rmse"] - b["metrics"]["incline_rmse"]) <= 0.05 * a["metrics"]["incline_rmse"] + 0.05
    bf16.run_cells()  # end to end, pre-training included, under bf16
    assert {r["status"] for r in folder16.read_records()} == {"ok"}
    assert folder16.read_manifest()["config"]["run"]["precision"] == "bf16"


def test_unknown_precision_is_refused(cli, tmp_path):
    with pytest.raises(ConfigError, match="run.precision: expected one of fp32, bf16, got 'fp16'"):
        resolve({}, ["run.precision=fp16"], discover())
    result = cli("run", "--suite", "quick", "--precision", "fp16", "--out", tmp_path / "out")
    assert result.exit_code == 2 and "--precision" in result.output
    assert not (tmp_path / "out").exists()


def test_batchnorm_statistics_stay_float32_under_bf16():
    # Regression: bf16 Gram products made a calibration-set variance negative (NaN predictions
    # of a meta-trained MAML model on the quick suite). The statistics must be the fp32 ones.
    from fewshotgait.engine import fused

    g = torch.Generator().manual_seed(6)
    params, buffers = model.init_params(CFG, g), model.init_buffers(CFG)
    d = fused.Dims(params)
    x = fused.normalize(3.0 + 0.05 * random_windows((2, 64), g, CFG), buffers)
    w = fused.uniform_weights(2, 64, x)

    def statistics():
        pbar, sigma = fused.patch_moments(x, w, d)
        mean, var = fused.batch_stats(params["conv.weight"], params["conv.bias"], pbar, sigma)
        fl = fused.effective(params, 2, buffers["bn_eps"], "batch", (pbar, sigma))
        return pbar, sigma, mean, var, fl.var

    fp32 = statistics()
    with precision.scope("bf16"):
        bf16 = statistics()
    for a, b in zip(fp32, bf16):
        assert b.dtype == torch.float32 and torch.equal(a, b)
    assert bool((bf16[3] >= 0).all())
