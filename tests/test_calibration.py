"""The simulator's calibration: the paper's pooled DE metrics and the fit's candidates."""
from __future__ import annotations

import math

import pytest

from fewshotgait.data.simulator import preset_values
from fewshotgait.errors import ConfigError
from fewshotgait.config import read_suite, resolve
from fewshotgait.harness.registry import discover
from fewshotgait.workflows.simfit import (
    FIT_SCALE,
    FREE_PARAMETERS,
    STYLE_SCALED,
    candidate_overrides,
    grid,
    loss,
    paper_de,
    pooled_de,
)


def _record(subject, mode, phase, mode_acc, rmse, n, method="de", steps=4, status="ok"):
    return {"subject": subject, "mode": mode, "method": method, "steps": steps, "status": status,
            "metrics": {"phase_accuracy": phase, "mode_accuracy": mode_acc, "incline_rmse": rmse, "n": n}}


def test_pooled_metrics_weight_windows_not_trials():
    records = [
        _record("S01", "LW", 0.9, 1.0, 2.0, 300), _record("S01", "SA", 0.5, 0.0, 20.0, 100),
        _record("S02", "LW", 0.8, 0.5, 4.0, 100), _record("S02", "LW", 0.6, 0.5, 0.0, 100),
        # ignored: another method, a failed record, a smaller step count of DE
        _record("S02", "LW", 0.0, 0.0, 90.0, 1000, method="maml"),
        _record("S02", "LW", 0.0, 0.0, 90.0, 1000, status="failed"),
        _record("S02", "LW", 0.0, 0.0, 90.0, 1000, steps=0),
    ]
    pooled = pooled_de(records, how="pooled")
    s1_phase = (0.9 * 300 + 0.5 * 100) / 400  # correct / total over the subject's windows
    s2_phase = (0.8 * 100 + 0.6 * 100) / 200
    assert pooled["average"]["phase_accuracy"] == pytest.approx((s1_phase + s2_phase) / 2)
    assert pooled["average"]["mode_accuracy"] == pytest.approx((300 / 400 + 0.5) / 2)
    s1_rmse = math.sqrt((2.0 ** 2 * 300 + 20.0 ** 2 * 100) / 400)
    s2_rmse = math.sqrt((4.0 ** 2 * 100 + 0.0) / 200)
    assert pooled["average"]["incline_rmse"] == pytest.approx((s1_rmse + s2_rmse) / 2)
    # per mode: pooled within the mode, then the mean over the subjects that have it
    assert pooled["modes"]["phase_accuracy"]["LW"] == pytest.approx((0.9 + 0.7) / 2)
    assert pooled["modes"]["incline_rmse"]["LW"] == pytest.approx((2.0 + math.sqrt(8.0)) / 2)
    assert pooled["modes"]["phase_accuracy"]["SA"] == pytest.approx(0.5)
    assert pooled["subjects"] == ["S01", "S02"]
    with pytest.raises(ConfigError, match="no ok records"):
        pooled_de(records, method="tl")


def test_the_default_average_weighs_each_mode_equally():
    records = [_record("S01", "LW", 0.9, 1.0, 2.0, 300), _record("S01", "SA", 0.5, 0.0, 20.0, 100),
               _record("S01", "SA", 0.7, 1.0, 10.0, 100), _record("S02", "LW", 0.8, 0.5, 4.0, 100)]
    result = pooled_de(records)
    assert result["aggregate"] == "mode_mean"
    s1 = (0.9 + (0.5 + 0.7) / 2) / 2  # LW pooled, SA pooled, then their mean: windows do not weigh
    assert result["average"]["phase_accuracy"] == pytest.approx((s1 + 0.8) / 2)
    s1_rmse = (2.0 + math.sqrt((20.0 ** 2 + 10.0 ** 2) / 2)) / 2
    assert result["average"]["incline_rmse"] == pytest.approx((s1_rmse + 4.0) / 2)
    assert result["modes"]["phase_accuracy"]["SA"] == pytest.approx(0.6)  # only S01 has SA


# The paper's DE row as printed: the S3 averages (Table I) and the per-mode values (Table II).
PRINTED_DE = {
    "average": {"phase_accuracy": 0.78, "mode_accuracy": 0.75, "incline_rmse": 9.51},
    "modes": {
        "phase_accuracy": {"LW": 0.87, "RA": 0.82, "RD": 0.82, "SA": 0.73, "SD": 0.66},
        "mode_accuracy": {"LW": 0.49, "RA": 0.95, "RD": 0.62, "SA": 0.76, "SD": 0.82},
        "incline_rmse": {"LW": 3.89, "RA": 3.55, "RD": 5.64, "SA": 17.79, "SD": 18.47},
    },
}


def test_the_fit_targets_the_papers_de_row_from_the_reference_file():
    target = paper_de()
    assert target == PRINTED_DE
    assert [list(target), list(target["average"]), list(target["modes"]["incline_rmse"])] == [
        list(PRINTED_DE), list(PRINTED_DE["average"]), list(PRINTED_DE["modes"]["incline_rmse"])]  # calibration.json's order


def test_loss_is_zero_at_the_paper_and_grows_away_from_it():
    at_paper = {"average": dict(PRINTED_DE["average"]), "modes": {k: dict(v) for k, v in PRINTED_DE["modes"].items()}}
    assert loss(at_paper) == 0.0
    off = {"average": {**PRINTED_DE["average"], "phase_accuracy": 0.81}, "modes": at_paper["modes"]}
    assert loss(off) == pytest.approx((0.03 / 0.03) ** 2)


def test_every_candidate_resolves_to_a_valid_de_run():
    registry = discover()
    suite, _ = read_suite("paper")
    clean = preset_values("clean")
    candidates = grid()
    assert len(candidates) == math.prod(len(v) for v in FREE_PARAMETERS.values())
    for candidate in candidates:
        config = resolve(suite, FIT_SCALE + candidate_overrides(candidate), registry)
        sim = config.data.simulator
        assert config.run.methods == ("de",)
        assert sim.c0_cv == candidate["c0_cv"]
        for name in STYLE_SCALED:
            assert getattr(sim, name) == pytest.approx(clean[name] * candidate["subject_style_scale"])


@pytest.mark.parametrize("command", ["fit-simulator", "calibrate"])
def test_the_simulator_fit_refuses_a_bad_setting_before_writing(tmp_path, command):
    """`data fit-simulator` (and `data calibrate`, its former name, which says the new one first)."""
    from click.testing import CliRunner

    from fewshotgait.cli import main

    out = tmp_path / "fit"
    result = CliRunner().invoke(main, ["data", command, "--out", str(out), "--set", "supervised.max_epoch=3"])
    assert result.exit_code == 2
    assert "unknown key 'supervised.max_epoch'" in result.output and "Traceback" not in result.output
    assert ("is now `data fit-simulator`" in result.output) == (command == "calibrate")
    assert not out.exists()
