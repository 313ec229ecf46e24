"""Executors: a process pool and a local Ray instance give the local executor's records exactly."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import fake_distribution
from test_harness import metric_view

from fewshotgait.recordings import write_recordings
from fewshotgait.results import RunFolder

TINY = Path(__file__).resolve().parent / "suites" / "tiny.toml"
COMMON = ["--suite", TINY, "--set", "run.methods=['de','ri']", "--set", "run.folds=['S01','S03']",
          "--set", "run.repeats=1"]

DIES = '''
import os
from fewshotgait.method import Method
from fewshotgait.training import finetune, random_init


class DiesOnS03(Method):
    name = "dies"
    description = "kills its worker process when adapting to S03"
    default_lr = 1e-3
    pretraining = "dies"
    settings_section = "dies"
    settings_defaults = {}

    def pretrain(self, context):
        pretrained = random_init(context)
        pretrained.info["train"] = sorted({t.subject for t in context.tasks})
        return pretrained

    def adapt(self, pretrained, calibration, steps, lr, seed):
        if os.environ.get("FEWSHOTGAIT_TEST_DIE") == "1" and "S03" not in pretrained.info["train"]:
            os._exit(3)
        return finetune(pretrained, calibration, steps, lr, bn="calibration")
'''


def fewshotgait(*args, env=None):
    return subprocess.run([sys.executable, "-m", "fewshotgait.cli", *map(str, args)], capture_output=True,
                          text=True, env={**os.environ, **(env or {})}, timeout=600)


@pytest.fixture(scope="module")
def local_records(tmp_path_factory):
    out = tmp_path_factory.mktemp("local") / "run"
    proc = fewshotgait("run", *COMMON, "--out", out)
    assert proc.returncode == 0, proc.stderr
    return metric_view(RunFolder(out).read_records())


def test_process_pool_gives_the_local_records(tmp_path, local_records):
    out = tmp_path / "run"
    proc = fewshotgait("run", *COMMON, "--executor", "processes", "--workers", "2", "--out", out)
    assert proc.returncode == 0, proc.stderr
    assert metric_view(RunFolder(out).read_records()) == local_records
    # Each artifact was computed once (by a worker) and saved by the driver.
    assert sorted(p.name.split("-")[0] for p in (out / "artifacts").glob("*.pt")) == ["ri", "ri", "supervised",
                                                                                       "supervised"]


def test_ray_gives_the_local_records(tmp_path, local_records):
    if os.environ.get("CI") != "true":
        pytest.importorskip("ray")  # CI installs the [ray] extra, so there this cannot skip
    out = tmp_path / "run"
    proc = fewshotgait("run", *COMMON, "--executor", "ray", "--workers", "2", "--out", out,
                       env={"RAY_ENABLE_UV_RUN_RUNTIME_ENV": "0"})
    assert proc.returncode == 0, proc.stderr
    assert metric_view(RunFolder(out).read_records()) == local_records


def test_a_dying_worker_is_retried_then_reported(tmp_path):
    site = tmp_path / "site"
    site.mkdir()
    fake_distribution(site, "dies", {"dies": "dies_plugin:DiesOnS03"}, "dies_plugin", DIES)
    out = tmp_path / "run"
    proc = fewshotgait("run", "--suite", TINY, "--set", "run.methods=['dies','de']", "--set", "run.folds=['S01','S03']",
                       "--set", "run.repeats=1", "--executor", "processes", "--workers", "2", "--out", out,
                       env={"PYTHONPATH": str(site), "FEWSHOTGAIT_TEST_DIE": "1"})
    assert proc.returncode == 1, proc.stderr
    records = RunFolder(out).read_records()
    failed = [r for r in records if r["status"] == "failed"]
    assert [(r["fold"], r["method"]) for r in failed] == [("S03", "dies")]
    assert "worker failed" in failed[0]["error"]
    assert {(r["fold"], r["method"]) for r in records if r["status"] == "ok"} == {("S01", "dies"), ("S01", "de"),
                                                                                 ("S03", "de")}
