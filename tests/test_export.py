"""`fewshotgait export`: the written TorchScript model computes what the harness's predictor computes."""
from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import fewshotgait
from fewshotgait.data.recordings import write_recordings
from fewshotgait.errors import FewShotGaitError
from fewshotgait.results.metrics import point_metrics
from fewshotgait.model import Labels, Outputs
from fewshotgait.workflows.export import adapted, export, load, windows

EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "run_exported_model.py"
TINY = {"data.window": 50, "run.methods": ["maml", "tl"], "run.repeats": 1, "run.protocol": "subject",
        "grid": {"calibration_seconds": [1.5, 3.5], "steps": [0, 2]},
        "report": {"s3_steps": 2, "s1_steps": 2, "confusion_steps": 2},
        "model": {"conv_filters": 8, "feature_dim": 32, "head_hidden": 16},
        "maml": {"meta_epochs": 1, "meta_batch": 8, "n_support": 20, "n_query": 30, "lr": 0.01},
        "supervised": {"max_epochs": 1, "samples_per_epoch": 1000, "validation_windows": 300, "bn_stat_windows": 1000},
        # Export is about the predictor, not the step rule: under the default summed-loss step these tiny
        # models at these lrs reach logits of 1e2 or diverge, and the comparisons below would test float32
        # rounding at that scale (or find no scored record) instead of the export.
        "finetune": {"step": "mean"}}


@pytest.fixture(scope="module")
def subject_run(tmp_path_factory):
    """A run under the `subject` protocol (one adaptation per subject and length, as export does),
    on recordings in a folder so that export and the example script can read them back."""
    where = tmp_path_factory.mktemp("export")
    data = fewshotgait.simulate(subjects=3, treadmill_seconds=12, treadmill_trials_per_condition=1, stair_trials=1,
                                seed=1)
    write_recordings(data, where / "rec")
    run = fewshotgait.run_suite("quick", data=where / "rec", out=where / "run", overrides=TINY, progress=False,
                                write=False)
    assert run.failures == []
    return where, run


@pytest.mark.parametrize("method", ["maml", "tl"])
def test_export_round_trips_the_harness_predictor_exactly(subject_run, tmp_path, method):
    where, run = subject_run
    written = export(run.path, method, "S02", tmp_path / "model.pt")
    assert written["torchscript"].is_file()
    module, info = load(written["torchscript"])
    assert info["channels"] == ["hip_l", "hip_r", "knee_l", "knee_r"] and info["window"] == 50 and info["steps"] == 2
    predictor, harness, fold, _, _ = adapted(run.path, method, "S02")
    points, _ = harness.points(fold, 0)
    x = harness.data.inputs(np.concatenate([p.evaluation for p in points]))
    with torch.no_grad():
        exported = module(x)
    reference = predictor.reference(x)  # model.forward at the predictor's state, chunked
    for a, b in zip(exported, reference):
        assert torch.equal(a, b)
    for a, b in zip(exported, predictor(x)):  # the folded fast path the harness scores with
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-4)


def test_exported_model_scores_what_the_run_recorded(subject_run, tmp_path):
    """Under the subject protocol the run adapted exactly the model export writes: scoring the
    export on each trial's evaluation windows gives the records' metrics at the S3 point."""
    where, run = subject_run
    written = export(run.path, "tl", "S03", tmp_path / "tl.pt")
    module, info = load(written["torchscript"])
    _, harness, fold, _, _ = adapted(run.path, "tl", "S03")
    records = {r["task"]: r for r in run.records().to_pylist()
               if r["method"] == "tl" and r["subject"] == "S03" and r["steps"] == 2 and r["calibration_seconds"] == 3.5}
    points, _ = harness.points(fold, 0)
    checked = 0
    for point in (p for p in points if p.calibration_seconds == 3.5):
        with torch.no_grad():
            outputs = Outputs(*module(harness.data.inputs(point.evaluation)))
        metrics = point_metrics(outputs, Labels(*harness.data.labels(point.evaluation)))
        record = records[point.task.trial]
        assert metrics["n"] == record["n"]
        for key in ("phase_accuracy", "mode_accuracy"):  # the harness scores through the folded path
            assert abs(metrics[key] - record[key]) <= 1.0 / record["n"] + 1e-12
        assert metrics["incline_rmse"] == pytest.approx(record["incline_rmse"], rel=1e-4)
        checked += 1
    assert checked == len(records) > 0


def test_export_adapts_on_the_set_and_seeds_the_harness_used(subject_run, monkeypatch):
    """Export's adaptation is the run's own: the harness's calls of adapt_sets for the cell, seen by
    a spy, hand the same calibration set, seed and FineTuning (mini-batch seed included)."""
    import fewshotgait.harness.scoring as scoring
    import fewshotgait.training as method_module

    _, run = subject_run
    calls = []
    real = method_module.adapt_sets

    def spy(method, pretrained, calibrations, steps, lr, seed, finetuning):
        calls.append((seed, finetuning, [c.x for c in calibrations]))
        return real(method, pretrained, calibrations, steps, lr, seed, finetuning)

    monkeypatch.setattr(method_module, "adapt_sets", spy)  # export imports it when called
    monkeypatch.setattr(scoring, "adapt_sets", spy)
    _, harness, fold, _, _ = adapted(run.path, "maml", "S02")
    (exported,) = calls
    calls.clear()
    method = harness.method_of("maml")
    harness.evaluate_cell(method, "maml", harness.folder.load_artifact(harness.pretrain_key(method, fold)[0]), fold, 0)
    assert len(calls) == 2  # one adaptation per calibration length, 1.5 s then 3.5 s (the S3 length)
    assert exported[:2] == calls[1][:2] and exported[0] != calls[0][0]
    assert len(exported[2]) == len(calls[1][2]) == 1 and torch.equal(exported[2][0], calls[1][2][0])


def test_example_script_runs_the_export_on_a_recording(subject_run, tmp_path):
    where, run = subject_run
    model_path = export(run.path, "tl", "S01", tmp_path / "tl.pt")["torchscript"]
    proc = subprocess.run([sys.executable, str(EXAMPLE), str(model_path), str(where / "rec"), "--subject", "S01"],
                          capture_output=True, text=True, check=True)
    last = proc.stdout.strip().splitlines()[-1]
    found = re.search(r"(\d+) windows, gait-phase accuracy ([\d.]+)", last)
    # The same computation from the package's side: every window of every trial of S01.
    module, info = load(model_path)
    data = fewshotgait.load_recordings(where / "rec")
    hits = n = 0
    for trial in data.trials_of("S01"):
        with torch.no_grad():
            phase = module(windows(trial.signals, info["window"]))[1].argmax(-1).numpy()
        hits += int((phase == trial.phase[info["window"] - 1:]).sum())
        n += len(phase)
    assert int(found.group(1)) == n
    assert float(found.group(2)) == pytest.approx(hits / n, abs=1e-6)


def test_export_refuses_bad_requests_in_one_line(subject_run, tmp_path):
    where, run = subject_run
    with pytest.raises(FewShotGaitError, match="not a held-out subject"):
        export(run.path, "tl", "S09", tmp_path / "m.pt")
    with pytest.raises(FewShotGaitError, match="not in this run"):
        export(run.path, "sft", "S01", tmp_path / "m.pt")
    proc = subprocess.run([sys.executable, "-m", "fewshotgait.cli", "export", str(run.path), "--method", "tl",
                           "--subject", "S01", "--out", str(tmp_path / "no" / "m.pt")], capture_output=True, text=True)
    assert proc.returncode == 2 and proc.stderr.strip().count("\n") == 0 and "does not exist" in proc.stderr
    assert not (tmp_path / "no").exists()


def test_a_run_on_data_in_memory_needs_the_data_again(api_example_run, tmp_path):
    run = api_example_run["run"]
    with pytest.raises(FewShotGaitError, match="in-memory dataset"):
        export(run.path, "tl", "S01", tmp_path / "m.pt")
    written = export(run.path, "tl", "S01", tmp_path / "m.pt", data=api_example_run["data"])
    assert written["torchscript"].is_file()
    other = fewshotgait.simulate(subjects=3, treadmill_seconds=12, treadmill_trials_per_condition=1, stair_trials=1,
                                 seed=5)
    with pytest.raises(FewShotGaitError, match="fingerprint"):
        export(run.path, "tl", "S01", tmp_path / "m.pt", data=other)


def test_onnx_is_written_and_agrees_with_torchscript(subject_run, tmp_path):
    # onnx and onnxscript are optional for users but in the test extra, so this runs wherever the tests do.
    import onnx
    from onnx.reference import ReferenceEvaluator

    where, run = subject_run
    written = export(run.path, "tl", "S02", tmp_path / "tl.pt")
    assert written["onnx"] == tmp_path / "tl.onnx" and written["onnx_note"] is None
    model = onnx.load(str(written["onnx"]))
    onnx.checker.check_model(model, full_check=True)
    # The file as the TorchScript-based exporter wrote it: opset 20, IR 9, one file, `x` in and the
    # three outputs by name, each with the dynamic first dimension "batch".
    assert [(o.domain, o.version) for o in model.opset_import] == [("", 20)] and model.ir_version == 9
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tl.onnx", "tl.pt"]
    dims = {v.name: [d.dim_param or d.dim_value for d in v.type.tensor_type.shape.dim]
            for v in (*model.graph.input, *model.graph.output)}
    assert dims == {"x": ["batch", 4, 50], "mode_logits": ["batch", 5], "phase_logits": ["batch", 4],
                    "incline_deg": ["batch"]}
    assert not any(n.metadata_props for n in model.graph.node)  # no source paths of this machine
    module, _ = load(written["torchscript"])
    evaluator = ReferenceEvaluator(str(written["onnx"]))
    for n in (1, 64):  # the model was exported from a batch of 2
        x = torch.randn(n, 4, 50, generator=torch.Generator().manual_seed(0))
        outputs = evaluator.run(None, {"x": x.numpy()})
        # float32 outputs up to ~4 in size: 1.3e-6 (3 ulp) is the largest difference measured with
        # torch 2.13.0's torch.export-based exporter, onnxscript 0.7.2 and onnx 1.24.0 (the same as the
        # TorchScript-based exporter's file); 1e-5 leaves room for another numpy's summation order.
        for a, b in zip(module(x), outputs):
            assert a.shape == b.shape
            np.testing.assert_allclose(a.detach().numpy(), b, rtol=0, atol=1e-5)


@pytest.mark.parametrize("absent", ["onnx", "onnxscript"])
def test_without_onnx_export_says_why(subject_run, tmp_path, monkeypatch, absent):
    import builtins

    real = builtins.__import__

    def without(name, *args, **kwargs):
        if name == absent or name.startswith(absent + "."):
            raise ImportError(f"no {absent} here")
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", without)
    where, run = subject_run
    written = export(run.path, "tl", "S02", tmp_path / "tl.pt")
    assert written["onnx"] is None
    assert "needs the 'onnx' and 'onnxscript' packages" in written["onnx_note"]
    assert f"'{absent}' is not installed" in written["onnx_note"]
    assert not (tmp_path / "tl.onnx").exists() and written["torchscript"].is_file()


class FixedBatch(torch.nn.Module):
    """A predictor whose code branches on the batch size."""

    def __init__(self, inner):
        super().__init__()
        self.inner = inner

    def forward(self, x):
        return self.inner(x) if x.shape[0] == 2 else self.inner(x[:1])


class ValueBranch(FixedBatch):
    """A predictor whose code branches on a value of its input."""

    def forward(self, x):
        return self.inner(x) if x.sum() > 0 else self.inner(-x)


# Tracing takes each branch below as a constant and says so: the point of the test.
@pytest.mark.filterwarnings("ignore::torch.jit.TracerWarning")
@pytest.mark.parametrize("wrapper, why", [
    # torch's ONNX exporter would export the example's batch size (torch.export's suggested fix)
    # without a word: export refuses that file.
    (FixedBatch, "torch.export fixed the batch dimension (first dimension of x: 2, mode_logits: 2,"),
    (ValueBranch, "torch's ONNX exporter failed (GuardOnDataDependentSymNode: Could not guard on data-dependent"),
])
def test_a_predictor_torch_export_cannot_follow_still_gives_torchscript(subject_run, tmp_path, monkeypatch, wrapper,
                                                                        why):
    """Tracing bakes such a branch in; torch.export cannot (the batch is dynamic, the value unknown):
    export writes the TorchScript file and says in one line why ONNX was skipped."""
    import fewshotgait.workflows.export as export_module

    real = export_module.as_module
    monkeypatch.setattr(export_module, "as_module", lambda predictor: wrapper(real(predictor)).eval())
    where, run = subject_run
    written = export(run.path, "tl", "S02", tmp_path / "tl.pt")
    assert written["torchscript"].is_file() and written["onnx"] is None
    assert written["onnx_note"].startswith(f"ONNX skipped: method 'tl': {why}")
    assert "\n" not in written["onnx_note"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tl.pt"]  # no ONNX, no temporary file left
