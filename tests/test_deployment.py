"""Deployment cost: what is measured, on what, how often, and how it is summarised per method."""
from __future__ import annotations

import json
import time

import pytest
import torch

from fewshotgait.harness import deployment
from fewshotgait.report import deployment as deployment_summary
from fewshotgait.training import Calibration, Method, Predictor
from fewshotgait.model import Labels, ModelConfig, init_buffers, init_params


def test_parameter_count_and_bytes_match_the_architecture():
    cfg = ModelConfig(channels=4, window=50, conv_filters=8, kernel_size=5, feature_dim=32, head_hidden=16)
    params = init_params(cfg, torch.Generator().manual_seed(0))
    buffers = init_buffers(cfg)
    f, c, k, length, h = 8, 4, 5, 50 - 5 + 1, 16
    # conv + BatchNorm affine + features Linear + three heads (mode: 5 out; phase, incline see h ++ 5 mode probs)
    expected = (f * c * k + f) + 2 * f + (32 * f * length + 32) + (16 * 32 + h + 5 * h + 5) \
        + (h * 37 + h + 4 * h + 4) + (h * 37 + h + h + 1)
    parameters, size = deployment.model_size(Predictor(params, buffers, "running"))
    assert parameters == expected
    buffer_values = 4 + 4 + f + f + 1  # input mean/std, BN mean/var, eps
    assert size == 4 * (expected + buffer_values)
    fixed = (torch.zeros(f), torch.ones(f))  # calibration statistics held by the predictor count too
    assert deployment.model_size(Predictor(params, buffers, fixed))[1] == size + 4 * 2 * f


class Counting(Method):
    """A method whose adapt records the step counts asked for, and whose predictor counts calls."""

    default_lr = 1e-3

    def __init__(self):
        self.steps, self.calls = [], []

    def adapt_many(self, pretrained, calibrations, steps, lr, seed, finetuning=None):
        self.steps.append(steps)
        method = self

        class Counted:
            def __call__(self, x):
                method.calls.append(tuple(x.shape))

        return [[Counted() for _ in range(steps + 1)] for _ in calibrations]


def test_one_step_is_timed_as_1_step_minus_0_steps_and_latency_at_batch_1():
    method = Counting()
    x = torch.randn(30, 4, 50)
    calibration = Calibration(x, Labels(torch.zeros(30, dtype=torch.long), torch.zeros(30, dtype=torch.long),
                                        torch.zeros(30)))
    predictor = method.adapt_many(None, [calibration], 4, 1e-3, 0)[0][4]
    method.steps.clear()
    block = deployment.measure(method, None, calibration, predictor, 1e-3, 0, None)
    assert sorted(method.steps) == [0] * deployment.FINETUNE_REPEATS + [1] * deployment.FINETUNE_REPEATS
    assert method.calls == [(1, 4, 50)] * (deployment.LATENCY_WARMUP + deployment.LATENCY_CALLS)
    # Counting's steps cost next to nothing (the step time itself: test_the_step_time_is_one_steps_cost_without_the_setup).
    assert block["finetune_step_s"] == pytest.approx(0, abs=0.005)
    assert block["latency_ms"] > 0 and block["calibration_windows"] == 30
    assert block["parameters"] is None and block["model_bytes"] is None  # a plugin predictor without params


class Sleeping(Method):
    """A method whose adaptation takes `setup_s` plus `step_s` per step of wall time (and no other)."""

    default_lr = 1e-3

    def __init__(self, setup_s, step_s):
        self.setup_s, self.step_s = setup_s, step_s

    def adapt_many(self, pretrained, calibrations, steps, lr, seed, finetuning=None):
        time.sleep(self.setup_s + self.step_s * steps)
        return [[None] * (steps + 1) for _ in calibrations]


@pytest.mark.parametrize("step_s", [0.02, 0.0])
def test_the_step_time_is_one_steps_cost_without_the_setup(step_s):
    # A few ms either way: time.sleep overshoots by up to about a scheduler tick on a loaded machine.
    measured = deployment.finetune_step_seconds(Sleeping(0.03, step_s), None, None, 1e-3, 0, None)
    assert measured == pytest.approx(step_s, abs=0.008)


def test_a_method_that_never_fine_tunes_has_no_step_time():
    method = Counting()
    method.default_lr = None
    assert deployment.finetune_step_seconds(method, None, None, 0.0, 0, None) is None and method.steps == []


def test_summary_is_the_median_over_cells_counting_each_cell_once():
    def cell(method, index, step, latency):
        block = {"finetune_step_s": step, "latency_ms": latency, "parameters": 10, "model_bytes": 40}
        return [{"method": method, "cell": f"S{index}/{method}/0", "timing": {"deployment": block}} for _ in range(7)]

    records = cell("tl", 1, 0.001, 1.0) + cell("tl", 2, 0.003, 5.0) + cell("tl", 3, 0.002, 2.0) \
        + cell("de", 1, None, 0.5) + [{"method": "de", "cell": "S2/de/0", "status": "failed"}]
    summary = deployment_summary.summarize(records)
    assert summary["tl"] == {"cells": 3, "finetune_step_s": 0.002, "latency_ms": 2.0, "parameters": 10,
                             "model_bytes": 40}
    assert summary["de"]["cells"] == 1 and summary["de"]["finetune_step_s"] is None
    headers, rows = deployment_summary.rows(summary)
    assert rows[0][:3] == ["tl", "2.00 ms", "2.000"] and len(headers) == len(rows[0])


def test_every_record_of_a_run_cell_carries_the_same_deployment_block(api_example_run):
    path = api_example_run["run"].path
    cells = {}
    for line in (path / "records.jsonl").read_text().splitlines():
        record = json.loads(line)
        cells.setdefault(record["cell"], []).append(json.dumps(record["timing"]["deployment"], sort_keys=True))
    assert cells and all(len(set(blocks)) == 1 for blocks in cells.values())
    summary = json.loads((path / "deployment.json").read_text())
    assert set(summary) == {"de", "tl"} and summary["de"]["finetune_step_s"] is None
    assert summary["tl"]["parameters"] == summary["de"]["parameters"] > 0
