"""Which within-subject aggregation the paper used, read off its own Tables I and II.

Table II gives each method's value per locomotion mode (over the nine held-out subjects); Table I's
Average gives its value over everything. A weighted mean of the five per-mode values with the
weights an aggregation implies must give the Average, within the tables' rounding: each printed
value is off by up to 0.005, so a weighted mean of them is too, and so is the Average it is
compared with (|difference| <= 0.005 + 0.005 = 0.01).

The weights come from the paper's design (Sec. "Terrains and walking speeds", independent of the
tables): LW at 3 speeds, RA and RD at 2 angles x 3 speeds, two 2-minute trials per treadmill
condition; SA and SD five 10-second trials each.
- per_condition: one unit per treadmill condition and per stair trial: 3 : 6 : 6 : 5 : 5.
- mode_mean: every mode the same: 1 : 1 : 1 : 1 : 1.
- pooled: every evaluation window the same: the windows left after 3.5 s of calibration, 6 LW trials
  x 116.5 s, 12 RA and 12 RD trials x 116.5 s, 5 SA and 5 SD trials x 6.5 s.
"""
from __future__ import annotations

import pytest

from fewshotgait.report import paper
from fewshotgait.report.aggregation import aggregate

MODES = ("LW", "RA", "RD", "SA", "SD")
ACCURACIES = ("phase_accuracy", "mode_accuracy")
CALIBRATION = 3.5
TREADMILL_TRIALS = {"LW": 3 * 2, "RA": 2 * 3 * 2, "RD": 2 * 3 * 2}  # conditions x two trials each
WEIGHTS = {
    "per_condition": {"LW": 3, "RA": 6, "RD": 6, "SA": 5, "SD": 5},
    "mode_mean": dict.fromkeys(MODES, 1),
    "pooled": {**{m: n * (120.0 - CALIBRATION) for m, n in TREADMILL_TRIALS.items()},
               "SA": 5 * (10.0 - CALIBRATION), "SD": 5 * (10.0 - CALIBRATION)},
}
TOLERANCE = 0.005 + 0.005  # the weighted mean's rounding + the Average's rounding


def weighted(values: dict, weights: dict) -> float:
    return sum(weights[m] * values[m] for m in MODES) / sum(weights.values())


def readings() -> dict:
    """(metric, method) -> (paper Average, {reading: weighted mean of Table II})."""
    results = paper.load()
    modes, subjects = results.tables["modes"], results.tables["subjects"]
    out = {}
    for metric in ACCURACIES:
        for method in modes.methods:
            values = {m: modes.cell(metric, method, m)["mean"] for m in MODES}
            out[(metric, method)] = (subjects.cell(metric, method, "Average")["mean"],
                                     {how: weighted(values, w) for how, w in WEIGHTS.items()})
    return out


def test_per_condition_weights_give_every_accuracy_average_of_table_one():
    cells = readings()
    assert len(cells) == 10
    for (metric, method), (average, values) in cells.items():
        assert abs(values["per_condition"] - average) <= TOLERANCE + 1e-12, (metric, method, values, average)


@pytest.mark.parametrize("how", ["mode_mean", "pooled"])
def test_the_other_readings_miss_an_average_by_more_than_rounding(how):
    misses = {key: values[how] - average for key, (average, values) in readings().items()
              if abs(values[how] - average) > TOLERANCE + 1e-12}
    assert misses, f"{how} fits every accuracy Average too: the test could not tell the readings apart"
    # mode_mean misses DE's and TL's mode accuracy (0.728 vs 0.75, 0.856 vs 0.87).
    if how == "mode_mean":
        assert set(misses) >= {("mode_accuracy", "de"), ("mode_accuracy", "tl")}


def test_the_aggregate_function_implements_those_weights():
    """aggregation.aggregate("per_condition") over records shaped like the paper's protocol gives the
    3:6:6:5:5 weighted mean of the per-mode values (and "mode_mean" the plain one)."""
    def records(values):
        out = []
        for mode in ("LW", "RA", "RD"):
            angles = ("0",) if mode == "LW" else ("5", "10")
            for angle in angles:
                for speed in ("0.7", "0.9", "1.1"):
                    for repeat in (1, 2):  # two trials of one condition: one unit
                        out.append({"mode": mode, "task": f"{mode}_{angle}deg_{speed}mps_{repeat}",
                                    "metrics": {"phase_accuracy": values[mode], "n": 1000 + repeat}})
        for mode in ("SA", "SD"):
            for repeat in range(1, 6):
                out.append({"mode": mode, "task": f"{mode}_33deg_{repeat}",
                            "metrics": {"phase_accuracy": values[mode], "n": 50}})
        return out

    values = {"LW": 0.9, "RA": 0.8, "RD": 0.7, "SA": 0.5, "SD": 0.4}
    assert aggregate(records(values), "phase_accuracy", "per_condition") == pytest.approx(
        (3 * 0.9 + 6 * 0.8 + 6 * 0.7 + 5 * 0.5 + 5 * 0.4) / 25)
    assert aggregate(records(values), "phase_accuracy", "mode_mean") == pytest.approx(sum(values.values()) / 5)
