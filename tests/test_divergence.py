"""Divergence is a result: a fine-tune past the bounds of docs/STATISTICS.md ("Diverged points") is
recorded as `diverged`, decided per step count, and the bound keys are checked."""
from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from fewshotgait.errors import ConfigError
from fewshotgait.harness.cells import Harness
from fewshotgait.config import read_suite, resolve
from fewshotgait.results.divergence import Bounds, calibration_loss, divergence
from fewshotgait.results.metrics import incline_rmse
from fewshotgait.harness.registry import MethodEntry, discover
from fewshotgait.results.run_folder import RunFolder
from fewshotgait.training import Predictor
from fewshotgait.model import Labels, LossWeights, Outputs

TINY = Path(__file__).parent / "suites" / "tiny.toml"
ONE_CELL = ["run.folds=['S01']", "run.repeats=1", "grid.steps=[0,1,2]", "grid.calibration_seconds=[3.5]"]


def tiny_harness(tmp_path, overrides, registry=None, dataset=None):
    """A harness on the tiny suite's simulated data; every harness of a test shares one run folder, so
    the supervised pre-training runs once."""
    from fewshotgait.data.datasets import dataset_for

    registry = registry or discover()
    suite, _ = read_suite(str(TINY))
    config = resolve(suite, ONE_CELL + list(overrides), registry)
    folder = RunFolder(tmp_path / "run")
    (folder.path / "artifacts").mkdir(parents=True, exist_ok=True)
    harness = Harness(config, registry, dataset if dataset is not None else dataset_for(config), folder)
    harness.plan()
    return harness


def cell(harness, name):
    fold = harness.folds[0]
    method = harness.method_of(name)
    return harness.evaluate_cell(method, name, harness.pretrained(method, fold), fold, 0)


def test_an_absurd_lr_is_diverged_with_a_finite_huge_rmse_and_a_normal_one_stays_ok(tmp_path):
    normal = tiny_harness(tmp_path, ["run.methods=['tl']"])
    records = cell(normal, "tl")
    assert records and {r["status"] for r in records} == {"ok"}
    assert all(r["metrics"]["incline_rmse"] < 90 for r in records)

    absurd = tiny_harness(tmp_path, ["run.methods=['tl']", "tl.lr=1e3"], dataset=normal.dataset)
    records = cell(absurd, "tl")
    assert {r["status"] for r in records if r["steps"] == 0} == {"ok"}
    one_step = [r for r in records if r["steps"] == 1]
    assert one_step and all(r["status"] == "diverged" and r["metrics"] is None for r in one_step)
    for r in one_step:  # finite and far beyond any incline: what used to count as ok
        assert r["divergence"]["rule"] == "incline_rmse"
        assert 90 < r["divergence"]["incline_rmse"] < math.inf
    assert all("divergence" not in r for r in records if r["status"] == "ok")

    # The same fine-tune without bounds (a run folder from before them): ok, with that RMSE.
    unbounded = tiny_harness(tmp_path, ["run.methods=['tl']", "tl.lr=1e3", "run.diverged_rmse_deg=inf",
                                        "run.diverged_loss_ratio=inf"], dataset=normal.dataset)
    again = {(r["task"], r["steps"]): r for r in cell(unbounded, "tl")}
    for r in one_step:
        assert again[(r["task"], 1)]["status"] == "ok"
        assert again[(r["task"], 1)]["metrics"]["incline_rmse"] == pytest.approx(r["divergence"]["incline_rmse"],
                                                                                  rel=1e-6)


class PhaseFlip:
    """TL's pre-training; its "fine-tune" leaves every weight but the gait-phase head's last bias, which
    it pushes 500 logits towards phase G1 from step 1 on. The incline head never reads the phase head,
    so the incline RMSE is exactly that of 0 steps, while the phase cross-entropy on the ~7/8 of the
    calibration windows that are not G1 grows to ~500: a calibration loss ~0.6 x 0.87 x 500 = 260, where
    the tiny suite's model starts below 8 on every trial (measured: 0.8 on level walking, 7.7 on stairs)."""

    name = "phaseflip"
    description = "test: a fine-tune that wrecks the phase head only"
    default_lr = 1e-3
    tunable = (1e-6, 1e-1)
    settings_section = "supervised"
    default_bn_stats = "running"
    fine_tunes = True
    lr_follows = None

    def __init__(self, supervised):
        self.supervised = supervised
        self.pretraining = supervised.pretraining
        self.settings_defaults = supervised.settings_defaults

    def pretrain(self, context):
        return self.supervised.pretrain(context)

    def adapt_many(self, pretrained, calibrations, steps, lr, seed, finetuning):
        start = Predictor(pretrained.params, pretrained.buffers, "running")
        flipped = dict(pretrained.params)
        bias = flipped["phase.2.bias"].clone()
        bias[0] += 500.0
        flipped["phase.2.bias"] = bias
        wrecked = Predictor(flipped, pretrained.buffers, "running")
        return [[start] + [wrecked] * steps for _ in calibrations]


def test_the_loss_ratio_bound_fires_where_the_rmse_stays_small(tmp_path):
    registry = discover()
    registry["phaseflip"] = MethodEntry("phaseflip", "tests", "0", "tests:PhaseFlip",
                                        method=PhaseFlip(registry["tl"].method))
    harness = tiny_harness(tmp_path, ["run.methods=['phaseflip']"], registry)
    records = cell(harness, "phaseflip")
    start = {r["task"]: r for r in records if r["steps"] == 0}
    assert {r["status"] for r in start.values()} == {"ok"}
    later = [r for r in records if r["steps"] > 0]
    assert later and {r["status"] for r in later} == {"diverged"}
    for r in later:
        block = r["divergence"]
        assert block["rule"] == "calibration_loss" and block["calibration_loss_ratio"] > 10
        # The incline is untouched: the same RMSE as at 0 steps, well inside the RMSE bound.
        assert block["incline_rmse"] == pytest.approx(start[r["task"]]["metrics"]["incline_rmse"], rel=1e-5)
        assert block["incline_rmse"] < 90


def outputs(n, incline, phase_logit=0.0):
    phase = torch.zeros(n, 4)
    phase[:, 0] = phase_logit
    return Outputs(torch.zeros(n, 5), phase, torch.full((n,), float(incline)))


def test_the_rule_closed_form():
    y = Labels(torch.zeros(8, dtype=torch.long), torch.arange(8) % 4, torch.zeros(8))
    # An incline off by exactly 100 deg everywhere has RMSE 100.
    assert incline_rmse(outputs(8, 100.0), y) == pytest.approx(100.0)
    bounds = Bounds(90.0, 10.0)
    assert divergence(outputs(8, 100.0), y, baseline_rmse=5.0, bounds=bounds)["rule"] == "incline_rmse"
    assert divergence(outputs(8, 80.0), y, baseline_rmse=5.0, bounds=bounds) is None
    # Already beyond the bound before any step: fine-tuning did not take it there.
    assert divergence(outputs(8, 100.0), y, baseline_rmse=95.0, bounds=bounds) is None
    # Uniform logits: CE = log 4 for phase and log 5 for mode, no incline error.
    weights = LossWeights(gait=0.6, incline=0.2, mode=0.2)
    assert calibration_loss(outputs(8, 0.0), y, weights) == pytest.approx(0.6 * math.log(4) + 0.2 * math.log(5))
    start = calibration_loss(outputs(8, 0.0), y, weights)
    assert divergence(outputs(8, 0.0), y, 0.0, bounds, 10.0 * start, start) is None  # at the bound: within
    block = divergence(outputs(8, 0.0), y, 0.0, bounds, 10.5 * start, start)
    assert block["rule"] == "calibration_loss" and block["calibration_loss_ratio"] == pytest.approx(10.5)
    nan = Outputs(torch.zeros(8, 5), torch.zeros(8, 4), torch.full((8,), math.nan))
    assert divergence(nan, y, 0.0, bounds)["rule"] == "non_finite"
    assert divergence(outputs(8, 1e30), y, 0.0, Bounds()) is None  # no bound: only non-finite diverges


@pytest.mark.parametrize("setting, message", [
    ("run.diverged_rmse_deg=0", "run.diverged_rmse_deg: must be a number > 0"),
    ("run.diverged_rmse_deg=-5", "run.diverged_rmse_deg: must be a number > 0"),
    ("run.diverged_rmse_deg=nan", "run.diverged_rmse_deg: must be a number > 0"),
    ("run.diverged_loss_ratio=1", "run.diverged_loss_ratio: must be > 1"),
    ("run.diverged_loss_ratio=ten", "expected a number"),
])
def test_bad_bounds_are_refused(setting, message):
    suite, _ = read_suite(str(TINY))
    with pytest.raises(ConfigError, match=message.replace(".", r"\.")):
        resolve(suite, [setting], discover())


def test_a_bad_bound_on_the_command_line_is_one_line_exit_2(tmp_path):
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "fewshotgait.cli", "run", "--suite", str(TINY), "--set",
                           "run.diverged_rmse_deg=-1", "--out", str(out)], capture_output=True, text=True)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "run.diverged_rmse_deg: must be a number > 0" in lines[0]
    assert not out.exists()


def test_load_run_gives_a_diverged_points_bound_as_columns():
    from fewshotgait.results.records import flatten

    row = flatten({"status": "diverged", "metrics": None, "divergence": {"rule": "incline_rmse",
                                                                        "incline_rmse": 1e26,
                                                                        "calibration_loss_ratio": None}})
    assert row["divergence_rule"] == "incline_rmse" and row["divergence_incline_rmse"] == 1e26
    assert row["incline_rmse"] is None
