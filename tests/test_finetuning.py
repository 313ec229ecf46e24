"""The fine-tuning protocol (method.FineTuning): step definitions, BatchNorm statistics, loss weights,
MAML's lr tied to alpha, and the error a plugin without `finetuning` in its signature gets."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from fast_path import FINETUNE_PATHS, only_fused  # tests/ is on sys.path

from fewshotgait import model
from fewshotgait.training import Calibration, FineTuning, Method, Pretrained, adapt_sets, interface_problem
from fewshotgait.model import Labels, LossWeights, ModelConfig
from fewshotgait.training import finetune_many, finetune_reference, minibatch_plan

D64 = torch.float64
SMALL = ModelConfig(window=16, conv_filters=5, kernel_size=5, feature_dim=10, head_hidden=8)
TINY = Path(__file__).parent / "suites" / "tiny.toml"


def pretrained_and_sets(seed=0, sizes=(13, 7, 10), dtype=D64):
    g = torch.Generator().manual_seed(seed)
    params = model.init_params(SMALL, g, dtype=dtype)
    buffers = model.init_buffers(SMALL, dtype=dtype)
    buffers.update(bn_mean=torch.randn(5, generator=g, dtype=dtype), bn_var=0.5 + torch.rand(5, generator=g, dtype=dtype))
    sets = []
    for n in sizes:
        x = 1 + 2 * torch.randn(n, SMALL.channels, SMALL.window, generator=g, dtype=dtype)
        y = Labels(torch.randint(0, 5, (n,), generator=g), torch.randint(0, 4, (n,), generator=g),
                   5 * torch.randn(n, generator=g, dtype=dtype))
        sets.append(Calibration(x, y))
    return Pretrained(params, buffers), sets


def assert_runs_close(got, want, rel=1e-9):
    for run_got, run_want in zip(got, want, strict=True):
        for a, b in zip(run_got, run_want, strict=True):
            for k in b.params:
                torch.testing.assert_close(a.params[k], b.params[k], rtol=rel, atol=rel)


@pytest.mark.parametrize("bn", ["running", "calibration"])
@pytest.mark.parametrize("step", ["mean", "sum", "minibatch"])
def test_fused_fine_tuning_equals_the_autograd_reference(step, bn):
    pre, sets = pretrained_and_sets()
    ft = FineTuning(step=step, batch_size=4, bn_stats=bn, weights=LossWeights(0.5, 0.3, 0.2), seed=11)
    with only_fused(FINETUNE_PATHS):
        got = finetune_many(pre, sets, 3, 0.05 if step != "sum" else 0.005, ft)
    plans = minibatch_plan(sets, 3, ft) if step == "minibatch" else [None] * len(sets)
    want = [finetune_reference(pre, c, 3, 0.05 if step != "sum" else 0.005, ft, batches=b) for c, b in zip(sets, plans)]
    assert_runs_close(got, want)
    if bn == "calibration":  # the predictor keeps the calibration set's statistics at the final parameters
        final = got[0][-1]
        mean, var = model.bn_batch_stats(final.params, pre.buffers, sets[0].x)
        torch.testing.assert_close(final.bn_stats[0], mean, rtol=1e-9, atol=1e-9)


def test_summed_loss_is_the_mean_loss_at_n_times_the_lr():
    pre, sets = pretrained_and_sets()
    with only_fused(FINETUNE_PATHS):
        summed = finetune_many(pre, sets, 2, 0.003, FineTuning(step="sum"))
    for run, c in zip(summed, sets):
        mean = finetune_reference(pre, c, 2, 0.003 * len(c.x), FineTuning(step="mean"))
        assert_runs_close([run], [mean])


def test_one_minibatch_epoch_visits_every_window_once_in_ceil_n_over_b_updates():
    _, sets = pretrained_and_sets()
    plan = minibatch_plan(sets, 2, FineTuning(step="minibatch", batch_size=4, seed=3))
    for epochs, c in zip(plan, sets):
        for batches in epochs:
            assert len(batches) == -(-len(c.x) // 4)
            assert sorted(np.concatenate(batches).tolist()) == list(range(len(c.x)))
    # A batch as large as the set is one full-batch step on the mean loss.
    pre, sets = pretrained_and_sets()
    whole = finetune_many(pre, sets, 2, 0.05, FineTuning(step="minibatch", batch_size=1000))
    assert_runs_close(whole, finetune_many(pre, sets, 2, 0.05, FineTuning(step="mean")))


def test_loss_weights_change_the_fine_tuned_parameters():
    pre, sets = pretrained_and_sets()
    default = finetune_many(pre, sets[:1], 1, 0.05, FineTuning())
    other = finetune_many(pre, sets[:1], 1, 0.05, FineTuning(weights=LossWeights(0.1, 0.8, 0.1)))
    assert not torch.allclose(default[0][1].params["phase.2.weight"], other[0][1].params["phase.2.weight"])
    # And a loss that only weighs the phase head leaves the incline head's output layer untouched.
    phase_only = finetune_many(pre, sets[:1], 1, 0.05, FineTuning(weights=LossWeights(1.0, 0.0, 0.0)))
    assert torch.equal(phase_only[0][1].params["incline.2.weight"], pre.params["incline.2.weight"])


class OldStyle(Method):
    """A plugin with the older five-argument adapt: no `finetuning`."""
    name, description, default_lr, pretraining, settings_section = "old", "old", 1e-3, "supervised", "supervised"

    def adapt(self, pretrained, calibration, steps, lr, seed):
        return finetune_many(pretrained, [calibration], steps, lr, bn="running")[0]


class OldDuck:
    """The same without the base class: adapt_many with five arguments."""
    name, description, default_lr, pretraining, settings_section = "duck", "duck", 1e-3, "supervised", "supervised"
    settings_defaults, tunable = {}, (1e-5, 1e-1)

    def pretrain(self, context):
        raise NotImplementedError

    def adapt_many(self, pretrained, calibrations, steps, lr, seed):
        raise AssertionError("never called")


class NewStyle(Method):
    name, description, default_lr, pretraining, settings_section = "new", "new", 1e-3, "supervised", "supervised"
    seen: list = []

    def adapt_many(self, pretrained, calibrations, steps, lr, seed, finetuning):
        NewStyle.seen.append(finetuning)
        return finetune_many(pretrained, calibrations, steps, lr, finetuning)


class KeywordsOnly(Method):
    """`finetuning` reached through **kwargs binds too."""
    name, description, default_lr, pretraining, settings_section = "kw", "kw", 1e-3, "supervised", "supervised"

    def adapt(self, pretrained, calibration, steps, lr, seed, **options):
        return finetune_many(pretrained, [calibration], steps, lr, options["finetuning"])[0]


def test_a_plugin_without_finetuning_is_refused_with_the_signature_it_needs():
    assert interface_problem(OldStyle()) == (
        "adapt(pretrained, calibration, steps, lr, seed) does not take `finetuning`; the signature is"
        " adapt(pretrained, calibration, steps, lr, seed, finetuning)")
    assert interface_problem(OldDuck()) == (
        "adapt_many(pretrained, calibrations, steps, lr, seed) does not take `finetuning`; the signature is"
        " adapt_many(pretrained, calibrations, steps, lr, seed, finetuning)")
    assert interface_problem(NewStyle()) is None and interface_problem(KeywordsOnly()) is None


def test_the_discovery_lists_an_old_signature_plugin_as_broken_without_stopping():
    from importlib.metadata import EntryPoint

    from fewshotgait.harness.registry import _load

    entry = _load(EntryPoint("old", f"{__name__}:OldStyle", "fewshotgait.methods"), "old-plugin", "0.1")
    assert entry.method is None
    assert entry.error.startswith("does not satisfy the Method interface: adapt(")
    assert "adapt(pretrained, calibration, steps, lr, seed, finetuning)" in entry.error
    assert _load(EntryPoint("new", f"{__name__}:NewStyle", "fewshotgait.methods"), "new-plugin", "0.1").error is None


def test_methods_receive_the_protocol_from_either_entry_point():
    pre, sets = pretrained_and_sets()
    ft = FineTuning(step="sum", bn_stats="calibration")
    NewStyle.seen.clear()
    adapt_sets(NewStyle(), pre, sets, 1, 0.01, 0, ft)
    assert len(NewStyle.seen) == 1 and NewStyle.seen[0] is ft
    # The single-set call is derived from adapt_many (and the other way round).
    one = NewStyle().adapt(pre, sets[0], 1, 0.01, 0, ft)
    assert_runs_close([one], [finetune_many(pre, sets[:1], 1, 0.01, ft)[0]])
    runs = adapt_sets(KeywordsOnly(), pre, sets, 1, 0.01, 0, ft)
    assert_runs_close(runs, finetune_many(pre, sets, 1, 0.01, ft))


def run_tiny(tmp_path, *overrides, name="run"):
    from click.testing import CliRunner

    from fewshotgait.cli import main

    out = tmp_path / name
    args = ["run", "--suite", str(TINY), "--set", "run.folds=['S01']", "--set", "run.repeats=1", "--out", str(out)]
    for o in overrides:
        args += ["--set", o]
    result = CliRunner().invoke(main, args, catch_exceptions=False)
    assert result.exit_code == 0, result.output
    records = [json.loads(line) for line in (out / "records.jsonl").read_text().splitlines()]
    return records, json.loads((out / "manifest.json").read_text())


def test_maml_fine_tunes_at_the_papers_lr_or_at_alpha_as_a_reading(tmp_path):
    """The default is the paper's 3e-4 (Sec. IV; issue 21); `maml.lr = "inner_lr"` fine-tunes at alpha."""
    records, manifest = run_tiny(tmp_path, "run.methods=['maml']", "maml.inner_lr=0.02", "maml.meta_epochs=1")
    assert {r["lr"] for r in records} == {3e-4}
    assert manifest["lr"]["maml"]["source"] == "default"
    assert manifest["methods"]["maml"]["bn_stats"] == "calibration"
    alpha, manifest = run_tiny(tmp_path, "run.methods=['maml']", "maml.inner_lr=0.02", "maml.meta_epochs=1",
                               "maml.lr=inner_lr", name="alpha")
    assert {r["lr"] for r in alpha} == {0.02} and manifest["lr"]["maml"]["source"] == "set"
    assert manifest["config"]["maml"]["lr"] == "inner_lr"
    # The fine-tuning lr is not a pre-training key: the meta-trained model is the same file.
    assert sorted(p.name for p in (tmp_path / "run" / "artifacts").iterdir()) == \
        sorted(p.name for p in (tmp_path / "alpha" / "artifacts").iterdir())


def test_loss_weights_and_bn_statistics_reach_the_run(tmp_path):
    base, _ = run_tiny(tmp_path, "run.methods=['de']", name="base")
    weighted, _ = run_tiny(tmp_path, "run.methods=['de']", "loss.gait=0.2", "loss.mode=0.6", name="weighted")
    assert [r["metrics"] for r in base] != [r["metrics"] for r in weighted]  # other weights, other model
    calibrated, manifest = run_tiny(tmp_path, "run.methods=['de']", "de.bn_stats='calibration'", name="cal")
    assert manifest["methods"]["de"]["bn_stats"] == "calibration"
    assert [r["metrics"] for r in base] != [r["metrics"] for r in calibrated]
    # The BN choice is not a pre-training key: DE reused the supervised model.
    assert {p.name for p in (tmp_path / "base" / "artifacts").iterdir()} == \
        {p.name for p in (tmp_path / "cal" / "artifacts").iterdir()}


def test_bad_protocol_values_are_refused():
    from fewshotgait.errors import ConfigError
    from fewshotgait.config import resolve
    from fewshotgait.harness.registry import discover

    registry = discover()
    for bad, message in [("finetune.step=epoch", "finetune.step"), ("finetune.batch_size=0", "finetune.batch_size"),
                         ("tl.bn_stats=batch", "tl.bn_stats"), ("maml.inner_step=epoch", "maml.inner_step"),
                         ("maml.lr=-1", "maml.lr"), ("maml.lr=alpha", "maml.lr")]:
        with pytest.raises(ConfigError, match=message):
            resolve({}, [bad], registry)


def test_loss_weights_reach_meta_training(tmp_path):
    from fewshotgait.results.run_folder import RunFolder

    def meta_trained(name, *extra):
        run_tiny(tmp_path, "run.methods=['maml']", "maml.meta_epochs=2", "grid.steps=[0]", *extra, name=name)
        (path,) = (tmp_path / name / "artifacts").glob("maml-*.pt")
        return RunFolder(tmp_path / name).load_artifact(path.stem).params

    default, weighted = meta_trained("w0"), meta_trained("w1", "loss.incline=0.7", "loss.gait=0.2", "loss.mode=0.1")
    assert not torch.allclose(default["conv.weight"], weighted["conv.weight"])
