"""The harness end to end on small data: resume, report, seeds, protocols, configuration."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from fewshotgait.errors import ConfigError
from fewshotgait.harness.cells import Harness
from fewshotgait.config import resolve
from fewshotgait.harness.registry import discover
from fewshotgait.results.run_folder import RunFolder
from fewshotgait.report.statistics import t_interval

TINY = Path(__file__).parent / "suites" / "tiny.toml"


def metric_view(records):
    """What must be reproducible: everything but wall-clock timing."""
    return sorted((json.dumps({k: v for k, v in r.items() if k != "timing"}, sort_keys=True) for r in records))


def fewshotgait(*args, **kwargs):
    return subprocess.run([sys.executable, "-m", "fewshotgait.cli", *map(str, args)], capture_output=True,
                          text=True, **kwargs)


# How long a run being interrupted may take to write the cells the interrupt waits for. A safety
# net only: the interrupt itself waits for progress, however long that takes on a loaded machine.
INTERRUPT_SAFETY_S = 900


def start_then_wait_for_cells(args, out: Path, cells: int, **popen) -> subprocess.Popen:
    """Start `fewshotgait ARGS --out OUT` in its own process group and return once `cells` complete
    cells are in OUT's records.jsonl (the caller then signals it); fails the test, clearly, if the
    run ends first or writes nothing within INTERRUPT_SAFETY_S."""
    # SIGINT at its default in the child: a shell's background job (`nohup pytest ... &`) starts with
    # SIGINT ignored, a child inherits that, and Python then installs no KeyboardInterrupt handler.
    proc = subprocess.Popen([sys.executable, "-m", "fewshotgait.cli", *map(str, args), "--out", str(out)],
                            start_new_session=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
                            **popen)
    folder, deadline = RunFolder(out), time.monotonic() + INTERRUPT_SAFETY_S
    while len(folder.completed_cells()) < cells:
        if proc.poll() is not None:
            pytest.fail(f"the run ended (exit {proc.returncode}) before it had written {cells} cell(s) to interrupt")
        if time.monotonic() > deadline:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            pytest.fail(f"safety timeout: fewer than {cells} cell(s) after {INTERRUPT_SAFETY_S} s; the run is"
                        " stuck, or this machine is far slower than any the test was sized for")
        time.sleep(0.1)
    return proc


def test_t_interval_equals_scipy():
    values = [0.71, 0.84, 0.79, 0.92, 0.66, 0.75]
    lo, hi = stats.t.interval(0.95, len(values) - 1, loc=np.mean(values), scale=stats.sem(values))
    ci = t_interval(values)
    assert ci["lo"] == pytest.approx(lo, abs=1e-12) and ci["hi"] == pytest.approx(hi, abs=1e-12)
    assert ci["mean"] == pytest.approx(np.mean(values)) and ci["n"] == 6


def test_set_overrides_and_refuses_bad_keys():
    registry = discover()
    config = resolve({}, ["maml.meta_epochs=50", "grid.steps=[0,1,2]", "run.protocol=subject"], registry)
    assert config.sections["maml"].meta_epochs == 50 and config.grid.steps == (0, 1, 2)
    assert config.run.protocol == "subject"
    assert resolve({"maml": {"meta_epochs": 7}}, [], registry).sections["maml"].meta_epochs == 7  # suite > defaults
    assert resolve({"maml": {"meta_epochs": 7}}, ["maml.meta_epochs=9"], registry).sections["maml"].meta_epochs == 9
    for bad, message in [("maml.meta_epoch=5", "unknown key 'maml.meta_epoch'"),
                         ("maml.meta_epochs=many", "expected an integer"),
                         ("grid.steps=[-1]", "grid.steps"),
                         ("run.repeats=0", "run.repeats"),
                         ("run.methods=['nope']", "unknown method 'nope'")]:
        with pytest.raises(ConfigError, match=message.replace("[", r"\[")):
            resolve({}, [bad], registry)


def test_cli_bad_set_exits_2_and_writes_nothing(tmp_path):
    proc = fewshotgait("run", "--suite", TINY, "--set", "maml.no_such_key=1", "--out", tmp_path / "out")
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines()[-1].startswith("fewshotgait: error: --set maml.no_such_key=1: unknown key")
    assert len(proc.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


def harness_for(tmp_path, dataset, overrides=(), name="run"):
    from fewshotgait.config import read_suite

    registry = discover()
    suite, _ = read_suite(str(TINY))
    config = resolve(suite, list(overrides), registry)
    folder = RunFolder(tmp_path / name)
    harness = Harness(config, registry, dataset, folder)
    folder.prepare(harness.manifest(harness.plan()), force=False)
    return harness, folder


def test_task_protocol_calibration_and_evaluation_share_no_frame(tmp_path, harness_dataset):
    harness, _ = harness_for(tmp_path, harness_dataset, ["run.eval_stride=1"])
    k = harness.window
    for fold in harness.folds:
        points, _ = harness.points(fold, 1)
        assert points
        for p in points:
            cal = set(np.concatenate([np.arange(e - k + 1, e + 1) for e in p.calibration]))
            ev = set(np.concatenate([np.arange(e - k + 1, e + 1) for e in p.evaluation]))
            assert not cal & ev
            assert all(p.task.start <= f < p.task.stop for f in cal | ev)


def test_method_records_do_not_depend_on_other_methods(tmp_path, harness_dataset):
    alone, folder_a = harness_for(tmp_path, harness_dataset, ["run.methods=['tl']", "run.folds=['S01']"], "a")
    alone.run_cells()
    both, folder_b = harness_for(tmp_path, harness_dataset, ["run.methods=['ri','tl']", "run.folds=['S01']"], "b")
    both.run_cells()
    tl_b = [r for r in folder_b.read_records() if r["method"] == "tl"]
    assert metric_view(folder_a.read_records()) == metric_view(tl_b)


def test_subject_protocol_runs_one_adaptation_per_subject(tmp_path, harness_dataset):
    harness, folder = harness_for(tmp_path, harness_dataset, ["run.protocol=subject", "run.methods=['tl']",
                                                           "run.folds=['S02']", "run.repeats=1"])
    harness.run_cells()
    records = folder.read_records()
    assert {r["protocol"] for r in records} == {"subject"}
    # Pooled calibration: every trial's record reports the pooled calibration set's size.
    at = [r for r in records if r["calibration_seconds"] == 1.5 and r["steps"] == 0]
    assert len({r["calibration_windows"] for r in at}) == 1
    assert at[0]["calibration_windows"] == 150 * len(at)


def test_interrupted_run_resumes_to_the_same_records(tmp_path, recordings):
    # Six repeats, as test_reliability's interrupt: the kill comes once the first cell is written,
    # with 35 cells still to run, so a watcher that a loaded machine schedules late still kills mid-run.
    common = ["run", "--suite", TINY, "--data", recordings, "--set", "run.methods=['ri','tl']",
              "--set", "run.repeats=6"]
    reference = fewshotgait(*common, "--out", tmp_path / "ref")
    assert reference.returncode == 0, reference.stderr
    out = tmp_path / "killed"
    proc = start_then_wait_for_cells(common, out, 1, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    partial = RunFolder(out).completed_cells()
    total = RunFolder(tmp_path / "ref").completed_cells()
    assert len(total) == 3 * 2 * 6 and 0 < len(partial) < len(total), "the kill should land mid-run"
    resumed = fewshotgait(*common, "--out", out)
    assert resumed.returncode == 0, resumed.stderr
    assert "resuming" in resumed.stderr
    assert metric_view(RunFolder(out).read_records()) == metric_view(RunFolder(tmp_path / "ref").read_records())
    # report rebuilds identical tables from the records alone
    first = fewshotgait("report", out, "--format", "json", "--no-files")
    again = fewshotgait("report", tmp_path / "ref", "--format", "json", "--no-files")
    assert first.returncode == 0 and first.stdout == again.stdout
    assert (out / "table_s2.md").read_text() == (tmp_path / "ref" / "table_s2.md").read_text()


def test_a_different_config_on_the_same_out_is_refused(tmp_path, recordings):
    common = ["run", "--suite", TINY, "--data", recordings, "--set", "run.methods=['de']", "--set", "run.folds=['S01']"]
    assert fewshotgait(*common, "--out", tmp_path / "o").returncode == 0
    proc = fewshotgait(*common, "--set", "run.repeats=1", "--out", tmp_path / "o")
    assert proc.returncode == 2 and "different configuration" in proc.stderr
    assert fewshotgait(*common, "--set", "run.repeats=1", "--out", tmp_path / "o", "--force").returncode == 0


def test_torn_last_line_is_ignored(tmp_path):
    folder = RunFolder(tmp_path)
    folder.append_cell("a", [{"x": 1}, {"x": 2}])
    with open(tmp_path / "records.jsonl", "a") as handle:
        handle.write('{"x": 3, "cell": "b", "cell_records": 2}\n{"x": 4, "ce')
    assert [r["x"] for r in folder.read_records()] == [1, 2]
    folder.compact()
    folder.append_cell("b", [{"x": 3}, {"x": 4}])
    assert [r["x"] for r in folder.read_records()] == [1, 2, 3, 4]


def test_pretraining_is_keyed_by_what_it_reads(tmp_path, harness_dataset):
    def key(method, *overrides):
        harness, _ = harness_for(tmp_path, harness_dataset, list(overrides), name=f"k{len(list(tmp_path.iterdir()))}")
        return harness.pretrain_key(harness.method_of(method), harness.folds[0])[0]

    base = key("maml")
    assert key("maml", "maml.lr=0.01") == base  # the fine-tuning lr: the same meta-trained model
    assert key("maml", "maml.meta_epochs=3") != base
    assert key("maml", "maml.inner_lr=0.02") != base
    assert key("tl", "supervised.lr=0.01") != key("tl")  # Adam's lr of supervised pre-training
    assert key("tl", "tl.lr=0.5") == key("tl")


def test_a_run_folder_from_before_run_precision_still_resumes(tmp_path, harness_dataset):
    """A schema-1 manifest without run.precision (it ran in fp32) is the same configuration as today's
    fp32 run, and its artifacts keep their key; bf16 is another configuration."""
    from conftest import stored_manifest

    from fewshotgait.results.run_folder import identities

    harness, _ = harness_for(tmp_path, harness_dataset, ["run.folds=['S01']"], "new")
    manifest = harness.manifest(harness.plan())
    old = stored_manifest(harness.config, schema=1, drop=[("run", "precision")], fingerprint=harness.fingerprint)
    assert identities(old, harness.registry) == identities(manifest, harness.registry)
    bf16, _ = harness_for(tmp_path, harness_dataset, ["run.folds=['S01']", "run.precision=bf16"], "bf16")
    assert identities(bf16.manifest(bf16.plan()), bf16.registry) != identities(manifest, harness.registry)
    assert bf16.pretrain_key(bf16.method_of("maml"), bf16.folds[0]) != harness.pretrain_key(
        harness.method_of("maml"), harness.folds[0])


