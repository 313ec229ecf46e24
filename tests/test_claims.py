"""The paper's claims as checks: each comparison's pass / fail / not distinguishable against
hand-computed paired t-tests, each claim on tables where it holds, fails or cannot be tested, and
every claim's verdict on the paper's own Tables I and II.

Hand-computed truth: with 3 subjects the t distribution has 2 degrees of freedom, whose tail has a
closed form: the two-sided p of t is 1 - t / sqrt(t^2 + 2), and its 95% quantile is
0.9 / sqrt(2 * 0.95 * 0.05) = 2.91999.
"""
from __future__ import annotations

import copy
import math

import pytest

from fewshotgait.config.sections import ReportSettings, RunSettings
from fewshotgait.config.tree import Config
from fewshotgait.report import claims, paper
from fewshotgait.report.claims import FAIL, NOT_DISTINGUISHABLE, NOT_TESTABLE, PASS
from fewshotgait.report.tables import Table

TASK = Config(run=RunSettings(protocol="task"), report=ReportSettings(s2_calibration_seconds=3.5))
SUBJECTS = ("S01", "S02", "S03")


def table(key: str, means: dict, values: dict | None = None) -> Table:
    """A run table from {metric: {method: {column: mean}}} (intervals of zero width), with optional
    per-subject values {metric: {method: {column: [v per subject]}}}."""
    columns = list(dict.fromkeys(c for by_method in means.values() for row in by_method.values() for c in row))
    methods = list(dict.fromkeys(m for by_method in means.values() for m in by_method))
    cells = {metric: {m: {c: {"mean": v, "half_width": 0.0, "lo": v, "hi": v, "n": 9} for c, v in row.items()}
                      for m, row in by_method.items()} for metric, by_method in means.items()}
    by_subject = {metric: {m: {c: dict(zip(SUBJECTS, vs)) for c, vs in row.items()} for m, row in by_method.items()}
                  for metric, by_method in (values or {}).items()}
    return Table(key, key, "column", columns, methods, cells, values=by_subject)


def verdict(number: int, tables: dict, confusion=None, config=TASK):
    return claims.evaluate(tables, confusion, config)[number - 1]


def p_two_sided_df2(differences) -> float:
    n = len(differences)
    mean = sum(differences) / n
    sd = math.sqrt(sum((d - mean) ** 2 for d in differences) / (n - 1))
    t = abs(mean) / (sd / math.sqrt(n))
    return 1 - t / math.sqrt(t * t + 2)


T95_DF2 = 0.9 / math.sqrt(2 * 0.95 * 0.05)


# S3 averages, close to the paper's Table I: every S3 claim holds on the point comparison.
AVERAGES = {"phase_accuracy": {"maml": 0.85, "ri": 0.36, "de": 0.78, "tl": 0.84, "sft": 0.79, "fomaml": 0.99},
            "mode_accuracy": {"maml": 1.00, "ri": 0.99, "de": 0.75, "tl": 0.87, "sft": 0.94, "fomaml": 0.10},
            "incline_rmse": {"maml": 2.67, "ri": 3.71, "de": 9.51, "tl": 3.42, "sft": 3.01, "fomaml": 99.0}}


def s3(averages=AVERAGES, values=None) -> dict:
    return {"s3_subjects": table("s3_subjects", {metric: {m: {"Average": v} for m, v in row.items()}
                                                 for metric, row in averages.items()}, values)}


def changed(metric, method, value):
    out = copy.deepcopy(AVERAGES)
    out[metric][method] = value
    return out


def test_the_paper_claims_carry_their_sentences():
    assert len(claims.CLAIMS) >= 11
    for claim in claims.CLAIMS:
        assert claim.source and len(claim.quote) > 20, claim.number
    assert not claims.CLAIMS[3].quoted and "Table I" in claims.CLAIMS[3].source  # claim 4: read from a table
    assert "more than half" in claims.CLAIMS[6].criterion and "Sub04" in claims.CLAIMS[6].quote


def test_every_claim_on_the_papers_own_tables():
    verdicts = claims.evaluate_on_paper(paper.load())
    assert [v.status for v in verdicts] == [PASS, PASS, PASS, PASS, NOT_DISTINGUISHABLE, PASS, PASS, NOT_TESTABLE,
                                            PASS, FAIL, NOT_TESTABLE, PASS]
    by_number = {v.number: v for v in verdicts}
    # Claim 5: MAML's phase stair gap (0.85 + 0.84) / 2 - (0.89 + 0.85 + 0.85) / 3 = -0.0183 (worse on stairs
    # by 0.018) against TL's 0.0267: 0.0083 apart, under the 0.01 minimum effect.
    assert any("below tl's: not distinguishable" in n for n in by_number[5].numbers)
    # Claim 10 fails on the paper's own numbers: RI 3.71 vs SFT 3.01 is 0.70 deg apart (margin 0.5).
    assert any("sft 3.01: fail" in n for n in by_number[10].numbers)
    assert any("tl 3.42: pass" in n for n in by_number[10].numbers)
    # Claim 7: SFT lowest for S01, S02, S03, S05, S08, S09 (not S04, S06, S07, as the paper says).
    assert "subjects: S01, S02, S03, S05, S08, S09" in by_number[7].numbers[0]
    assert "only the S1 point at 3.5 s" in by_number[6].coverage and "S2 point at 4 steps" in by_number[2].coverage
    assert "0-step" in by_number[11].reason and "confusion" in by_number[8].reason
    assert all(c["test"] in ("point", "count") for v in verdicts for c in v.comparisons)


# --------------------------------------------------------------------- the paired test, by hand
PHASE_VALUES = {"maml": [0.86, 0.87, 0.88], "ri": [0.36] * 3, "de": [0.78] * 3, "sft": [0.79] * 3}


def phase_s3(tl_values) -> dict:
    values = {"phase_accuracy": {m: {"Average": v} for m, v in {**PHASE_VALUES, "tl": tl_values}.items()}}
    means = {metric: {m: {"Average": v} for m, v in row.items() if m != "fomaml"} for metric, row in AVERAGES.items()}
    means["phase_accuracy"] = {m: {"Average": sum(v) / 3} for m, v in {**PHASE_VALUES, "tl": tl_values}.items()}
    return {"s3_subjects": table("s3_subjects", means, values)}


def tl_comparison(result) -> dict:
    return next(c for c in result.comparisons if c["what"].startswith("phase") and " tl " in c["what"])


@pytest.mark.parametrize("gains, status", [
    ([0.02, 0.03, 0.04], PASS),  # mean 0.03, t = 5.196: p = 0.035 < 0.05, and >= 0.01
    ([0.05, -0.01, 0.02], NOT_DISTINGUISHABLE),  # mean 0.02, t = 1.155: p = 0.368
    ([0.004, 0.005, 0.006], NOT_DISTINGUISHABLE),  # p = 0.013, but a mean of 0.005 is below the minimum effect
    ([-0.02, -0.03, -0.04], FAIL),  # TL shown better than MAML
])
def test_a_better_comparison_is_a_paired_t_test_with_a_minimum_effect(gains, status):
    tl = [m - g for m, g in zip(PHASE_VALUES["maml"], gains)]
    comparison = tl_comparison(verdict(1, phase_s3(tl)))
    assert comparison["test"] == "paired t" and comparison["status"] == status
    p = float(comparison["detail"].split("p = ")[1])
    assert p == pytest.approx(p_two_sided_df2(gains), rel=1e-2)


def test_a_claim_fails_if_one_comparison_fails_and_is_undecided_if_one_is():
    maml = PHASE_VALUES["maml"]
    assert verdict(1, phase_s3([m - g for m, g in zip(maml, [0.05, -0.01, 0.02])])).status == NOT_DISTINGUISHABLE
    assert verdict(1, phase_s3([m + g for m, g in zip(maml, [0.02, 0.03, 0.04])])).status == FAIL
    # the others: point comparisons on the means (no values); all pass with the paired phase test passing
    assert verdict(1, phase_s3([m - g for m, g in zip(maml, [0.02, 0.03, 0.04])])).status == PASS


def s1_incline(tl_values, sft_values=None) -> dict:
    ri = [3.7, 3.8, 3.9]
    rows = {"ri": ri, "tl": tl_values, **({"sft": sft_values} if sft_values else {})}
    means = {"incline_rmse": {m: {3.0: sum(v) / 3, 3.5: sum(v) / 3} for m, v in rows.items()}}
    values = {"incline_rmse": {m: {3.0: v, 3.5: v} for m, v in rows.items()}}
    return {"s1": table("s1", means, values)}


@pytest.mark.parametrize("differences, status", [
    ([0.0, 0.1, -0.1], PASS),  # mean 0, 90% CI +/- 2.92 * 0.1 / sqrt(3) = 0.169: inside +/- 0.5
    ([0.3, 0.0, 0.6], NOT_DISTINGUISHABLE),  # mean 0.3 +/- 0.506: [-0.21, 0.81] crosses 0.5
    ([0.8, 0.9, 0.7], FAIL),  # mean 0.8 +/- 0.169: [0.63, 0.97], wholly above 0.5
])
def test_an_about_equal_comparison_is_an_equivalence_test(differences, status):
    tl = [r - d for r, d in zip([3.7, 3.8, 3.9], differences)]
    result = verdict(10, s1_incline(tl))
    assert [c["status"] for c in result.comparisons] == [status, status]  # 3.0 s and 3.5 s
    assert result.status == status
    mean = sum(differences) / 3
    sd = math.sqrt(sum((d - mean) ** 2 for d in differences) / 2)
    lo = mean - T95_DF2 * sd / math.sqrt(3)
    assert f"[{lo:+.3g}," in result.comparisons[0]["detail"]


def test_claim_6_reads_more_than_two_and_a_half_seconds():
    lengths = [1.5, 2.0, 2.5, 3.0, 3.5]
    means = {"mode_accuracy": {"ri": {1.5: 0.5, 2.0: 0.7, 2.5: 0.80, 3.0: 0.95, 3.5: 0.97},
                               "de": dict.fromkeys(lengths, 0.75), "tl": dict.fromkeys(lengths, 0.87),
                               "sft": dict.fromkeys(lengths, 0.91)}}
    result = verdict(6, {"s1": table("s1", means)})
    assert result.status == PASS  # RI below them at 2.5 s does not count: "more than 2.5 s"
    assert {c["what"].split(",")[0] for c in result.comparisons} == {"3 s", "3.5 s"}
    means["mode_accuracy"]["ri"][3.0] = 0.915  # 0.005 above SFT: below the minimum effect
    assert verdict(6, {"s1": table("s1", means)}).status == NOT_DISTINGUISHABLE
    means["mode_accuracy"]["ri"][3.0] = 0.85
    assert verdict(6, {"s1": table("s1", means)}).status == FAIL
    early = {"mode_accuracy": {m: {s: v for s, v in row.items() if s <= 2.5} for m, row in means["mode_accuracy"].items()}}
    assert verdict(6, {"s1": table("s1", early)}).status == NOT_TESTABLE


# ------------------------------------------------------------------- claims on point tables
def test_claim_1_best_s3_average():
    assert verdict(1, s3()).status == PASS  # fomaml takes no part
    result = verdict(1, s3(changed("incline_rmse", "maml", 3.2)))  # SFT's 3.01 is lower
    assert result.status == FAIL
    assert "incline: maml 3.20 better than sft 3.01: fail (difference -0.19, minimum effect 0.1)" in result.numbers
    assert verdict(1, s3(changed("mode_accuracy", "ri", 1.0))).status == NOT_DISTINGUISHABLE  # a tie
    assert verdict(1, s3({m: {"maml": v["maml"]} for m, v in AVERAGES.items()})).status == NOT_TESTABLE
    assert verdict(1, {}).status == NOT_TESTABLE


def s2(maml_incline_at_3=2.0) -> dict:
    steps = [0, 1, 2, 3, 4]
    means = {"phase_accuracy": {"maml": dict.fromkeys(steps, 0.9), "de": dict.fromkeys(steps, 0.8),
                                "tl": {0: 0.8, 1: 0.85, 2: 0.86, 3: 0.87, 4: 0.88}},
             "mode_accuracy": {"maml": {0: 0.5, 1: 0.9, 2: 1.0, 3: 1.0, 4: 1.0}, "de": dict.fromkeys(steps, 0.7),
                               "tl": {0: 0.7, 1: 0.8, 2: 0.98, 3: 0.98, 4: 0.98}},
             "incline_rmse": {"maml": {0: 9.0, 1: 4.0, 2: 2.5, 3: maml_incline_at_3, 4: 1.9},
                              "de": dict.fromkeys(steps, 5.0), "tl": {0: 5.0, 1: 4.0, 2: 3.0, 3: 2.9, 4: 2.8}}}
    return {"s2": table("s2", means)}


def test_claim_2_maml_beats_every_baseline_from_two_steps():
    assert verdict(2, s2()).status == PASS  # worse at 0 steps does not count
    assert verdict(2, s2(maml_incline_at_3=3.1)).status == FAIL  # TL's 2.90 is 0.2 deg better at 3 steps
    assert verdict(2, s2(maml_incline_at_3=2.95)).status == NOT_DISTINGUISHABLE  # 0.05 deg: below 0.1


def test_claim_11_at_zero_steps():
    result = verdict(11, s2())  # MAML 0.9 vs DE 0.8 phase: 0.1 apart, not "matches"
    assert result.status == FAIL and result.comparisons[0]["status"] == FAIL
    assert [c["status"] for c in result.comparisons[1:]] == [PASS, PASS]  # DE better on mode and incline


def test_claim_3_ri_profile_under_the_task_protocol():
    assert verdict(3, s3()).status == PASS
    assert verdict(3, s3(changed("mode_accuracy", "ri", 0.94))).status == FAIL  # below 0.95
    assert verdict(3, s3(changed("phase_accuracy", "ri", 0.55))).status == FAIL  # not < 0.5
    assert verdict(3, s3(changed("phase_accuracy", "de", 0.30))).status == FAIL  # RI above DE
    subject = TASK.replace(run=RunSettings(protocol="subject"))
    result = verdict(3, s3(), config=subject)
    assert result.status == NOT_TESTABLE and "task protocol" in result.reason


def test_claim_4_de_worst_incline():
    assert verdict(4, s3()).status == PASS  # fomaml's 99 deg takes no part: no paper row
    assert verdict(4, s3(changed("incline_rmse", "ri", 10.0))).status == FAIL
    assert verdict(4, s3(changed("incline_rmse", "ri", 9.6))).status == NOT_DISTINGUISHABLE  # 0.09 < 0.1
    assert verdict(4, s3(changed("incline_rmse", "ri", 9.51))).status == NOT_DISTINGUISHABLE  # tied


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
    # TL's phase gap: 0.86 - (0.80 + 0.83) / 2 = 0.045; MAML's 0.01
    assert "phase stair gap of tl +0.045 above 0: pass (difference +0.045, minimum effect 0.01)" in result.numbers
    assert verdict(5, modes(tl_sa_phase=0.90)).status == FAIL  # TL no worse on stairs: gap -0.005 vs MAML's 0.01
    assert verdict(5, modes(maml_sd_incline=10.0)).status == FAIL  # MAML's gap 4.2 > TL's 3.4
    no_stairs = modes()["s3_modes"]
    no_stairs.columns = ["LW", "RA", "RD"]
    result = verdict(5, {"s3_modes": no_stairs})
    assert result.status == NOT_TESTABLE and "SA, SD" in result.reason


def test_claim_7_sft_lowest_incline_for_most_subjects_and_the_treadmill_modes():
    subjects = {"S01": 2.0, "S02": 2.0, "S03": 5.0}
    others = {"maml": 3.0, "tl": 3.5}
    means = {"incline_rmse": {"sft": {**subjects, "Average": 3.0},
                              **{m: {**dict.fromkeys(subjects, v), "Average": v} for m, v in others.items()}}}
    per_mode = {"incline_rmse": {"sft": dict.fromkeys(("LW", "RA", "RD"), 1.5),
                                 **{m: dict.fromkeys(("LW", "RA", "RD"), v) for m, v in others.items()}}}
    tables = {"s3_subjects": table("s3_subjects", means), "s3_modes": table("s3_modes", per_mode)}
    result = verdict(7, tables)
    assert result.status == PASS and result.numbers[0].startswith("sft lowest incline RMSE for 2 of 3 subjects")
    means["incline_rmse"]["sft"]["S02"] = 4.0  # now lowest for 1 of 3
    assert verdict(7, {**tables, "s3_subjects": table("s3_subjects", means)}).status == FAIL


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
    assert result.status == FAIL and result.comparisons[1]["what"].startswith("ri: 20.0% of errors adjacent")
    assert verdict(8, {}, {"maml": even}).status == FAIL
    assert verdict(8, {}, {"fomaml": opposite}).status == NOT_TESTABLE  # no paper method
