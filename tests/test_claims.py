"""The paper's claims as checks: each verdict on tables where the claim is known to hold, known to
fail, or cannot be tested; and the paper's own Tables I and II satisfy the claims they support."""
from __future__ import annotations

import copy

import pytest

from fewshotgait.report import claims, paper
from fewshotgait.report.claims import FAIL, NOT_TESTABLE, PASS
from fewshotgait.report.tables import Table

TASK = {"run": {"protocol": "task"}, "report": {"s2_calibration_seconds": 3.5}}
METRICS = ("phase_accuracy", "mode_accuracy", "incline_rmse")


def table(key: str, means: dict) -> Table:
    """A run table from {metric: {method: {column: mean}}} (intervals of zero width)."""
    columns = list(dict.fromkeys(c for by_method in means.values() for row in by_method.values() for c in row))
    methods = list(dict.fromkeys(m for by_method in means.values() for m in by_method))
    cells = {metric: {m: {c: {"mean": v, "half_width": 0.0, "lo": v, "hi": v, "n": 9} for c, v in row.items()}
                      for m, row in by_method.items()} for metric, by_method in means.items()}
    return Table(key, key, "column", columns, methods, cells)


def verdict(number: int, tables: dict, confusion=None, config=TASK):
    return claims.evaluate(tables, confusion, config)[number - 1]


# S3 averages, close to the paper's Table I: every S3 claim holds.
AVERAGES = {"phase_accuracy": {"maml": 0.85, "ri": 0.36, "de": 0.78, "tl": 0.84, "sft": 0.79, "fomaml": 0.99},
            "mode_accuracy": {"maml": 1.00, "ri": 1.00, "de": 0.75, "tl": 0.87, "sft": 0.94, "fomaml": 0.10},
            "incline_rmse": {"maml": 2.67, "ri": 3.71, "de": 9.51, "tl": 3.42, "sft": 3.01, "fomaml": 99.0}}


def s3(averages=AVERAGES) -> dict:
    return {"s3_subjects": table("s3_subjects", {metric: {m: {"Average": v} for m, v in row.items()}
                                                 for metric, row in averages.items()})}


def changed(metric, method, value):
    out = copy.deepcopy(AVERAGES)
    out[metric][method] = value
    return out


def test_the_papers_own_tables_pass_the_claims_they_support():
    verdicts = claims.evaluate(paper.as_tables(paper.load()), None, TASK)
    assert [v.status for v in verdicts] == [PASS, NOT_TESTABLE, PASS, PASS, PASS, NOT_TESTABLE, PASS, NOT_TESTABLE]
    assert "the run has no S2 table" in verdicts[1].reason and "the run has no S1 table" in verdicts[5].reason


def test_claim_1_best_s3_average():
    assert verdict(1, s3()).status == PASS  # mode 1.00 ties RI's: a tie counts as best; fomaml takes no part
    result = verdict(1, s3(changed("incline_rmse", "maml", 3.2)))  # SFT's 3.01 is lower
    assert result.status == FAIL and "incline: maml 3.20, ri 3.71, de 9.51, tl 3.42, sft 3.01" in result.numbers
    assert verdict(1, s3(changed("phase_accuracy", "maml", 0.8))).status == FAIL
    assert verdict(1, s3({m: {"maml": v["maml"]} for m, v in AVERAGES.items()})).status == NOT_TESTABLE
    assert verdict(1, {}).status == NOT_TESTABLE


def s2(maml_incline_at_3=2.0) -> dict:
    steps = [0, 1, 2, 3, 4]
    means = {"phase_accuracy": {"maml": dict.fromkeys(steps, 0.9), "de": dict.fromkeys(steps, 0.8),
                                "tl": {0: 0.8, 1: 0.85, 2: 0.86, 3: 0.87, 4: 0.88}},
             "mode_accuracy": {"maml": {0: 0.5, 1: 0.9, 2: 1.0, 3: 1.0, 4: 1.0}, "de": dict.fromkeys(steps, 0.7),
                               "tl": {0: 0.7, 1: 0.8, 2: 1.0, 3: 1.0, 4: 1.0}},
             "incline_rmse": {"maml": {0: 9.0, 1: 4.0, 2: 2.5, 3: maml_incline_at_3, 4: 1.9},
                              "de": dict.fromkeys(steps, 5.0), "tl": {0: 5.0, 1: 4.0, 2: 3.0, 3: 2.9, 4: 2.8}}}
    return {"s2": table("s2", means)}


def test_claim_2_maml_beats_every_baseline_from_two_steps():
    result = verdict(2, s2())
    assert result.status == PASS  # worse at 0 steps does not count; mode 1.0 = 1.0 is a tie, allowed
    assert "3 steps, incline: maml 2.00, de 5.00, tl 2.90" in result.numbers
    assert verdict(2, s2(maml_incline_at_3=2.95)).status == FAIL  # TL's 2.90 is better at 3 steps
    early = {"s2": table("s2", {metric: {k: {s: c["mean"] for s, c in row.items() if s < 2} for k, row in by.items()}
                                for metric, by in s2()["s2"].cells.items()})}
    assert verdict(2, early).status == NOT_TESTABLE and ">= 2" in verdict(2, early).reason


def test_claim_3_ri_profile_under_the_task_protocol():
    assert verdict(3, s3()).status == PASS
    assert verdict(3, s3(changed("mode_accuracy", "ri", 0.94))).status == FAIL  # below 0.95
    assert verdict(3, s3(changed("phase_accuracy", "ri", 0.55))).status == FAIL  # not < 0.5
    low_de = changed("phase_accuracy", "de", 0.30)  # RI (0.36) not below every pre-trained method
    assert verdict(3, s3(low_de)).status == FAIL
    subject = {"run": {"protocol": "subject"}, "report": TASK["report"]}
    result = verdict(3, s3(), config=subject)
    assert result.status == NOT_TESTABLE and "task protocol" in result.reason


def test_claim_4_de_worst_incline():
    assert verdict(4, s3()).status == PASS  # fomaml's 99 deg takes no part: no paper row
    assert verdict(4, s3(changed("incline_rmse", "ri", 9.6))).status == FAIL
    assert verdict(4, s3(changed("incline_rmse", "ri", 9.51))).status == PASS  # tied worst


def modes(tl_sa_phase=0.80, maml_sd_incline=3.0) -> dict:
    """Per-mode means: DE, TL, SFT clearly worse on stairs, MAML a little."""
    def row(treadmill, stairs):
        return {"LW": treadmill, "RA": treadmill, "RD": treadmill, "SA": stairs, "SD": stairs}

    means = {"phase_accuracy": {"maml": row(0.86, 0.85), "de": row(0.84, 0.70),
                                "tl": {**row(0.86, 0.83), "SA": tl_sa_phase}, "sft": row(0.86, 0.70),
                                "ri": row(0.40, 0.30)},
             "mode_accuracy": {m: row(1.0, 1.0) for m in ("maml", "de", "tl", "sft", "ri")},
             "incline_rmse": {"maml": {**row(2.3, 3.0), "SD": maml_sd_incline}, "de": row(4.4, 18.0),
                              "tl": row(2.1, 5.5), "sft": row(1.6, 5.2), "ri": row(3.6, 4.2)}}
    return {"s3_modes": table("s3_modes", means)}


def test_claim_5_stairs_hurt_the_supervised_methods_more_than_maml():
    result = verdict(5, modes())
    assert result.status == PASS
    # phase gaps: (treadmill mean) - (stair mean); TL: 0.86 - (0.80 + 0.83) / 2 = 0.045
    assert result.numbers[0] == "phase stair gap: maml +0.010, de +0.140, tl +0.045, sft +0.160"
    assert result.numbers[1] == "incline stair gap: maml +0.70 deg, de +13.60 deg, tl +3.40 deg, sft +3.60 deg"
    assert verdict(5, modes(tl_sa_phase=0.90)).status == FAIL  # TL no worse on stairs: gap -0.005
    assert verdict(5, modes(maml_sd_incline=10.0)).status == FAIL  # MAML's gap 4.2 > TL's 3.4
    no_stairs = modes()["s3_modes"]
    no_stairs.columns = ["LW", "RA", "RD"]
    result = verdict(5, {"s3_modes": no_stairs})
    assert result.status == NOT_TESTABLE and "SA, SD" in result.reason


def s1(ri_at_3=0.95) -> dict:
    lengths = [1.5, 2.0, 2.5, 3.0, 3.5]
    means = {"mode_accuracy": {"ri": {1.5: 0.5, 2.0: 0.7, 2.5: 0.92, 3.0: ri_at_3, 3.5: 0.97},
                               "de": dict.fromkeys(lengths, 0.75), "tl": dict.fromkeys(lengths, 0.87),
                               "sft": dict.fromkeys(lengths, 0.91), "maml": dict.fromkeys(lengths, 1.0)}}
    return {"s1": table("s1", means)}


def test_claim_6_ri_mode_accuracy_from_two_and_a_half_seconds():
    result = verdict(6, s1())
    assert result.status == PASS  # below them at 1.5 and 2 s does not count; MAML takes no part
    assert result.numbers[0] == "2.5 s, mode: ri 0.920, de 0.750, tl 0.870, sft 0.910"
    assert verdict(6, s1(ri_at_3=0.91)).status == FAIL  # ties SFT: not above it


def test_claim_7_sft_beats_de():
    assert verdict(7, s3()).status == PASS
    assert verdict(7, s3(changed("mode_accuracy", "sft", 0.75))).status == FAIL  # a tie is no win
    assert verdict(7, s3(changed("incline_rmse", "sft", 9.6))).status == FAIL
    without_sft = {m: {k: v for k, v in row.items() if k != "sft"} for m, row in AVERAGES.items()}
    assert verdict(7, s3(without_sft)).status == NOT_TESTABLE


def test_adjacent_share_counts_the_cycle_both_ways():
    # rows true G1..G4, columns predicted. Adjacent pairs: G1-G2, G2-G3, G3-G4 and G4-G1.
    matrix = [[50, 3, 1, 7],   # G1: 3 (G2) + 7 (G4, across the cycle's wrap) adjacent, 1 opposite
              [2, 60, 4, 5],   # G2: 2 + 4 adjacent, 5 opposite (G4)
              [0, 6, 70, 1],   # G3: 6 + 1 adjacent
              [8, 9, 2, 40]]   # G4: 8 (G1) + 2 (G3) adjacent, 9 opposite (G2)
    share, errors = claims.adjacent_share(matrix)
    assert errors == 48 and share == pytest.approx((10 + 6 + 7 + 10) / 48)
    assert claims.adjacent_share([[5, 0, 0, 0], [0, 5, 0, 0], [0, 0, 5, 0], [0, 0, 0, 5]]) == (None, 0)


def test_claim_8_errors_between_adjacent_phases():
    adjacent = [[90, 5, 0, 5], [5, 90, 5, 0], [0, 5, 90, 5], [5, 0, 5, 90]]
    opposite = [[90, 1, 8, 1], [1, 90, 1, 8], [8, 1, 90, 1], [1, 8, 1, 90]]
    even = [[90, 1, 1, 1], [1, 90, 1, 1], [1, 1, 90, 1], [1, 1, 1, 90]]  # exactly 2/3 adjacent: not "mostly"
    assert verdict(8, {}, {"maml": adjacent, "de": adjacent}).status == PASS
    result = verdict(8, {}, {"maml": adjacent, "ri": opposite})
    assert result.status == FAIL and result.numbers == ["adjacent share of errors: maml 100.0% of 40, ri 20.0% of 40"]
    assert verdict(8, {}, {"maml": even}).status == FAIL
    assert verdict(8, {}, {"fomaml": opposite}).status == NOT_TESTABLE  # no paper method
