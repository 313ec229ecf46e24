"""The paper's claims, each encoded from the sentence that states it, as checks on a run's tables.

Each claim carries its source: the paper's section and a short quotation (or, marked as such, the
project's paraphrase; claim 4 is read from Table I, no sentence states it). A claim is a list of
comparisons; each comparison is pass, fail or not distinguishable, and so is the claim: fail if
any comparison fails, pass if all pass, otherwise not distinguishable. A claim whose table,
method or grid point is missing is "not testable".

How a comparison decides: fewshotgait.report.verdicts (docs/STATISTICS.md, "Claims").

Only the paper's five methods take part (maml, ri, de, tl, sft); fomaml and plugins have no paper
claim. `evaluate_on_paper` runs every claim on the paper's Tables I and II, where Table I's Average
also stands for the S1 point at 3.5 s and the S2 point at 4 steps (the same calibration and steps);
the other S1 and S2 points and the confusion matrices are figures only.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from fewshotgait.config.sections import ReportSettings, RunSettings
from fewshotgait.config.tree import Config
from fewshotgait.data.schema import PHASES
from fewshotgait.report.verdicts import (
    ALPHA,
    FAIL,
    MARGIN,
    MIN_EFFECT,
    NOT_DISTINGUISHABLE,
    NOT_TESTABLE,
    OUTPUTS,
    PASS,
    SHORT,
    Untestable,
    Verdict,
    View,
    better,
    combine,
    greater,
    grid_columns,
    level,
    need_others,
    similar,
)

BASELINES = ("ri", "de", "tl", "sft")
PAPER_METHODS = ("maml", *BASELINES)
PRETRAINED = ("maml", "de", "tl", "sft")  # the paper's methods with a pre-training stage
SUPERVISED = ("de", "tl", "sft")
TREADMILL, STAIRS = ("LW", "RA", "RD"), ("SA", "SD")

RI_PHASE_BELOW = 0.5
RI_MODE_AT_LEAST = 0.95
S1_BEST_FROM_SECONDS = 2.0  # "as calibration data increases to 2 s and beyond"
S1_SUFFICIENT_ABOVE_SECONDS = 2.5  # "with sufficient calibration data (e.g., >2.5 s)": 3.0 and 3.5 s
S2_FROM_STEPS = 2  # "with just one or two fine-tuning steps"
# With four phases in a cycle, two of the three wrong phases of any true phase are adjacent to it:
# errors spread evenly over the wrong phases would be 2/3 adjacent.
ADJACENT_CHANCE = 2 / 3


# ---------------------------------------------------------------------------------- the claims
def claim_1(view: View, config: Config, verdict: Verdict) -> None:
    view.need("s3_subjects", "maml", "Average")
    for metric in OUTPUTS:
        for other in need_others(view, "s3_subjects", BASELINES, "Average"):
            better(view, verdict, "s3_subjects", metric, "maml", other, "Average")


def claim_2(view: View, config: Config, verdict: Verdict) -> None:
    for step in grid_columns(view, "s2", lambda s: s >= S2_FROM_STEPS, f"step count >= {S2_FROM_STEPS}"):
        view.need("s2", "maml", step)
        for metric in OUTPUTS:
            for other in need_others(view, "s2", BASELINES, step):
                better(view, verdict, "s2", metric, "maml", other, step, f"{step} steps, {SHORT[metric]}")
    seconds = config.report.s2_calibration_seconds
    if seconds != 3.5:
        verdict.coverage = f"the run's S2 calibration is {seconds:g} s; the paper's 3.5 s"


def claim_3(view: View, config: Config, verdict: Verdict) -> None:
    if config.run.protocol != "task":
        raise Untestable(f"protocol '{config.run.protocol}': RI's mode accuracy of the paper comes from the"
                         " task protocol, where each calibration set holds its trial's mode")
    view.need("s3_subjects", "ri", "Average", ("phase_accuracy", "mode_accuracy"))
    for other in need_others(view, "s3_subjects", PRETRAINED, "Average", ("phase_accuracy",), "pre-trained method"):
        better(view, verdict, "s3_subjects", "phase_accuracy", other, "ri", "Average")
    level(verdict, "ri phase", view.mean("s3_subjects", "phase_accuracy", "ri", "Average"), RI_PHASE_BELOW, True)
    level(verdict, "ri mode", view.mean("s3_subjects", "mode_accuracy", "ri", "Average"), RI_MODE_AT_LEAST, False)


def claim_4(view: View, config: Config, verdict: Verdict) -> None:
    view.need("s3_subjects", "de", "Average", ("incline_rmse",))
    for other in need_others(view, "s3_subjects", ("maml", "ri", "tl", "sft"), "Average", ("incline_rmse",),
                             "other paper method"):
        better(view, verdict, "s3_subjects", "incline_rmse", other, "de", "Average")


def stair_gaps(view: View, metric: str, method: str) -> tuple[float, dict | None]:
    """(gap of the mode means, per-subject gaps or None): mean over SA, SD minus mean over LW, RA,
    RD, signed so that > 0 is worse on stairs."""
    sign = 1.0 if metric == "incline_rmse" else -1.0

    def gap(value_of) -> float:
        stairs = sum(value_of(m) for m in STAIRS) / len(STAIRS)
        treadmill = sum(value_of(m) for m in TREADMILL) / len(TREADMILL)
        return round(sign * (stairs - treadmill), 12) + 0.0  # float noise off: equal means give exactly 0

    point = gap(lambda mode: view.mean("s3_modes", metric, method, mode))
    by_mode = {mode: view.values("s3_modes", metric, method, mode) for mode in TREADMILL + STAIRS}
    if not all(by_mode.values()):
        return point, None
    subjects = set.intersection(*(set(v) for v in by_mode.values()))
    return point, {s: gap(lambda mode: by_mode[mode][s]) for s in sorted(subjects)}


def claim_5(view: View, config: Config, verdict: Verdict) -> None:
    table = view.table("s3_modes")
    missing = [m for m in TREADMILL + STAIRS if m not in table.columns]
    if missing:
        raise Untestable(f"the per-mode table has no {', '.join(missing)}")
    metrics = ("phase_accuracy", "incline_rmse")
    usable = [m for m in ("maml", *SUPERVISED)
              if all(view.mean("s3_modes", metric, m, mode) is not None
                     for metric in metrics for mode in TREADMILL + STAIRS)]
    if "maml" not in usable or len(usable) < 2:
        raise Untestable("needs maml and at least one of de, tl, sft in the per-mode table")
    for metric in metrics:
        gaps = {m: stair_gaps(view, metric, m) for m in usable}
        text = (lambda g: f"{g:+.2f} deg") if metric == "incline_rmse" else (lambda g: f"{g:+.3f}")
        for m in usable[1:]:
            point, values = gaps[m]
            zeros = None if values is None else dict.fromkeys(values, 0.0)
            status, test, detail = greater(point, 0.0, values, zeros, MIN_EFFECT[metric])
            verdict.add(f"{SHORT[metric]} stair gap of {m} {text(point)} above 0", status, test, detail)
        for m in usable[1:]:
            status, test, detail = greater(gaps[m][0], gaps["maml"][0], gaps[m][1], gaps["maml"][1],
                                           MIN_EFFECT[metric])
            verdict.add(f"{SHORT[metric]} stair gap of maml {text(gaps['maml'][0])} below {m}'s", status, test,
                        detail)


def claim_6(view: View, config: Config, verdict: Verdict) -> None:
    for seconds in grid_columns(view, "s1", lambda s: s > S1_SUFFICIENT_ABOVE_SECONDS,
                                f"calibration length > {S1_SUFFICIENT_ABOVE_SECONDS:g} s"):
        view.need("s1", "ri", seconds, ("mode_accuracy",))
        for other in need_others(view, "s1", SUPERVISED, seconds, ("mode_accuracy",), "pre-trained baseline"):
            better(view, verdict, "s1", "mode_accuracy", "ri", other, seconds, f"{seconds:g} s, mode")


def claim_7(view: View, config: Config, verdict: Verdict) -> None:
    subjects_table = view.table("s3_subjects")
    view.need("s3_subjects", "sft", "Average", ("incline_rmse",))
    others = need_others(view, "s3_subjects", ("maml", "ri", "de", "tl"), "Average", ("incline_rmse",),
                         "other paper method")
    subjects = [c for c in subjects_table.columns if c != "Average"]
    def lowest_at(subject) -> bool:
        mine = view.mean("s3_subjects", "incline_rmse", "sft", subject)
        theirs = [view.mean("s3_subjects", "incline_rmse", m, subject) for m in others]
        return mine is not None and all(v is None or v > mine for v in theirs)

    lowest = [s for s in subjects if lowest_at(s)]
    most = len(lowest) > len(subjects) / 2
    verdict.add(f"sft lowest incline RMSE for {len(lowest)} of {len(subjects)} subjects (more than half)",
                PASS if most else FAIL, "count", "subjects: " + (", ".join(lowest) or "none"))
    missing = [m for m in TREADMILL if m not in view.table("s3_modes").columns]
    if missing:
        raise Untestable(f"the per-mode table has no {', '.join(missing)}")
    for mode in TREADMILL:
        for other in view.present("s3_modes", others, mode, ("incline_rmse",)):
            better(view, verdict, "s3_modes", "incline_rmse", "sft", other, mode, f"{mode}, incline")


def adjacent_share(matrix) -> tuple[float | None, float]:
    """(share of errors between cyclically adjacent phases, errors); share None without errors.
    Counts or shares alike (report.confusion "windows" or "per_condition")."""
    n = len(PHASES)
    errors = adjacent = 0
    for i, row in enumerate(matrix):
        for j, count in enumerate(row):
            if i != j:
                errors += count
                adjacent += count if (i - j) % n in (1, n - 1) else 0
    return (adjacent / errors if errors else None), errors


def claim_8(view: View, config: Config, verdict: Verdict) -> None:
    methods = [m for m in PAPER_METHODS if m in view.confusion]
    if not methods:
        raise Untestable("the run has no gait-phase confusion counts at its confusion point")
    for method in methods:
        share, errors = adjacent_share(view.confusion[method])
        status = PASS if share is None or share > ADJACENT_CHANCE else FAIL
        verdict.add(f"{method}: {'no errors' if share is None else f'{share:.1%}'} of errors adjacent"
                    f" (more than {ADJACENT_CHANCE:.0%})", status, "point", f"errors {errors:g}")


def claim_9(view: View, config: Config, verdict: Verdict) -> None:
    for seconds in grid_columns(view, "s1", lambda s: s >= S1_BEST_FROM_SECONDS,
                                f"calibration length >= {S1_BEST_FROM_SECONDS:g} s"):
        view.need("s1", "maml", seconds)
        for metric in OUTPUTS:
            for other in need_others(view, "s1", BASELINES, seconds):
                better(view, verdict, "s1", metric, "maml", other, seconds, f"{seconds:g} s, {SHORT[metric]}")


def claim_10(view: View, config: Config, verdict: Verdict) -> None:
    for seconds in grid_columns(view, "s1", lambda s: s > S1_SUFFICIENT_ABOVE_SECONDS,
                                f"calibration length > {S1_SUFFICIENT_ABOVE_SECONDS:g} s"):
        view.need("s1", "ri", seconds, ("incline_rmse",))
        for other in need_others(view, "s1", ("tl", "sft"), seconds, ("incline_rmse",)):
            similar(view, verdict, "s1", "incline_rmse", "ri", other, seconds, f"{seconds:g} s, incline")


def claim_11(view: View, config: Config, verdict: Verdict) -> None:
    if 0 not in view.table("s2").columns:
        raise Untestable("the S2 table has no 0-step point")
    for method in ("maml", "de"):
        view.need("s2", method, 0)
    similar(view, verdict, "s2", "phase_accuracy", "maml", "de", 0, "0 steps, phase")
    for metric in ("mode_accuracy", "incline_rmse"):
        better(view, verdict, "s2", metric, "de", "maml", 0, f"0 steps, {SHORT[metric]}")


def claim_12(view: View, config: Config, verdict: Verdict) -> None:
    for method in ("tl", "maml"):
        view.need("s3_subjects", method, "Average", ("phase_accuracy",))
    subjects = [c for c in view.table("s3_subjects").columns if c != "Average"]
    for subject in subjects:
        if len(view.present("s3_subjects", ("tl", "maml"), subject, ("phase_accuracy",))) == 2:
            similar(view, verdict, "s3_subjects", "phase_accuracy", "tl", "maml", subject, f"{subject}, phase")
    modes = view.table("s3_modes").columns
    for mode in [m for m in modes if m != "Average"]:
        if len(view.present("s3_modes", ("tl", "maml"), mode, ("phase_accuracy",))) == 2:
            similar(view, verdict, "s3_modes", "phase_accuracy", "tl", "maml", mode, f"{mode}, phase")


@dataclass(frozen=True)
class Claim:
    number: int
    claim: str
    criterion: str
    check: Callable[[View, dict, Verdict], None]
    source: str  # the paper's section
    quote: str  # the sentence, or the project's paraphrase (quoted False)
    quoted: bool = True


GENERALISATION = "Sec. V, Comparison on generalization across subjects and locomotion modes"
DATA_EFFICIENCY = "Sec. V, Comparison on data efficiency of adaptation (S1)"
COMPUTATION = "Sec. V, Comparison on computation efficiency of adaptation (S2)"
BETTER = ("better: paired t across subjects, p < 0.05 and a mean difference of at least the minimum effect"
          " (accuracy 0.01, incline 0.1 deg)")
EQUAL = "about equal: paired t equivalence (TOST, 90% CI inside +/- 0.03 accuracy or 0.5 deg)"

CLAIMS = (
    Claim(1, "MAML has the best S3 average on all three outputs",
          f"at the S3 point's Average, MAML better than each of RI, DE, TL, SFT on gait phase, mode and incline"
          f" ({BETTER})", claim_1, GENERALISATION,
          "MAML consistently outperforms all baselines on average, across subjects and locomotion modes"
          " (encoded: the 'on average' part)"),
    Claim(2, "With one or two fine-tuning steps, MAML outperforms every baseline on all three outputs (S2)",
          f"in the S2 table, at every step count >= {S2_FROM_STEPS}, MAML better than each of RI, DE, TL, SFT on"
          f" gait phase, mode and incline ({BETTER})", claim_2, COMPUTATION,
          "with just one or two fine-tuning steps, MAML rapidly outperforms all baseline methods across all"
          " three estimation problems"),
    Claim(3, "RI's gait-phase accuracy is far below the pre-trained methods', its mode accuracy high (task protocol)",
          f"task protocol; at the S3 Average, every pre-trained method (MAML, DE, TL, SFT) better than RI on gait"
          f" phase ({BETTER}); RI's gait phase < {RI_PHASE_BELOW:g} and mode >= {RI_MODE_AT_LEAST:g} (the"
          " project's levels for 'significantly' and 'strongly')", claim_3, DATA_EFFICIENCY,
          "RI underperforms significantly in gait phase classification ... RI's comparatively stronger"
          " performance in locomotion mode classification"),
    Claim(4, "DE has the worst S3 incline RMSE (read from Table I)",
          f"at the S3 Average, each of MAML, RI, TL, SFT better than DE on incline ({BETTER})", claim_4,
          "Table I (no sentence states it)", "DE's incline RMSE is the highest in Table I's Average column",
          quoted=False),
    Claim(5, "DE, TL and SFT are worse on stairs than on the treadmill; MAML much less so",
          f"per-mode table; stair gap = mean over SA, SD minus mean over LW, RA, RD (> 0: worse on stairs), per"
          f" subject; for gait phase and incline, each of DE, TL, SFT has a gap above 0, and MAML's gap is below"
          f" each of theirs ({BETTER})", claim_5, GENERALISATION,
          "DE, TL, and SFT ... exhibit elevated errors in stair scenarios (SA and SD) compared to treadmill"
          " walking (LW, RA, and RD). In contrast, MAML maintains robust performance across all locomotion modes"),
    Claim(6, "With more than 2.5 s of calibration, RI beats DE, TL and SFT on mode accuracy (S1)",
          f"in the S1 table, at every calibration length > {S1_SUFFICIENT_ABOVE_SECONDS:g} s (3.0 and 3.5 s in"
          f" the paper), RI better than each of DE, TL, SFT on mode accuracy ({BETTER})", claim_6,
          DATA_EFFICIENCY, "With sufficient calibration data (e.g., >2.5 s), RI surpasses all methods that rely on"
          " pre-training, except MAML, in locomotion mode classification"),
    Claim(7, "SFT has the lowest incline RMSE for most subjects and for LW, RA and RD",
          f"S3: SFT's incline RMSE is the lowest of the paper's methods for more than half of the subjects (the"
          f" paper: 6 of 9, all but Sub04, Sub06, Sub07; a count of point comparisons), and in LW, RA and RD SFT"
          f" better than each other method on incline ({BETTER})", claim_7, GENERALISATION,
          "SFT yields the lowest incline RMSE for most subjects (except Sub04, Sub06, and Sub07) and for most"
          " locomotion modes (except SA and SD)"),
    Claim(8, "Gait-phase errors sit mostly between adjacent phases (G1-G2-G3-G4-G1 is a cycle)",
          f"gait-phase confusion at the confusion point (report.confusion weighting): for every paper method,"
          f" errors between adjacent phases are more than {ADJACENT_CHANCE:.0%} of its errors (the share if"
          " errors fell evenly on the three wrong phases; a point check)", claim_8,
          "Sec. V, Analysis of gait phase misclassification",
          "Most gait phase misclassifications tend to occur between adjacent phases across all methods"),
    Claim(9, "From 2 s of calibration, MAML is the best on all three outputs (S1)",
          f"in the S1 table, at every calibration length >= {S1_BEST_FROM_SECONDS:g} s, MAML better than each of"
          f" RI, DE, TL, SFT on gait phase, mode and incline ({BETTER})", claim_9, DATA_EFFICIENCY,
          "As calibration data increases to 2 s and beyond, the proposed MAML-based estimation framework"
          " consistently reaches the highest accuracy for all three estimation problems among all approaches"),
    Claim(10, "With more than 2.5 s of calibration, RI's incline RMSE is about that of TL and SFT (S1)",
          f"in the S1 table, at every calibration length > {S1_SUFFICIENT_ABOVE_SECONDS:g} s, RI's incline RMSE"
          f" about equal to TL's and to SFT's ({EQUAL})", claim_10, DATA_EFFICIENCY,
          "Also, RI achieves similar accuracy as TL and SFT in incline angle estimation"),
    Claim(11, "At 0 steps MAML matches DE on gait phase and is slightly worse on mode and incline (S2)",
          f"in the S2 table at 0 steps: MAML about equal to DE on gait phase ({EQUAL}); DE better than MAML on"
          f" mode and incline ({BETTER}; 'slightly' sets no upper bound here)", claim_11, COMPUTATION,
          "while MAML matches DE in gait phase classification at zero finte-tuning steps, it performs slightly"
          " worse in locomotion mode and incline angle estimation"),
    Claim(12, "TL is comparable to MAML on gait phase across all subjects and locomotion modes",
          f"S3: TL's gait-phase accuracy about equal to MAML's for every subject (one value each: a point"
          f" comparison) and in every mode ({EQUAL})", claim_12, GENERALISATION,
          "TL performs comparably to MAML in gait phase classification across all subjects and locomotion modes"),
)


def run_claims(view: View, config: Config) -> list[Verdict]:
    verdicts = []
    for claim in CLAIMS:
        verdict = Verdict(claim.number, claim.claim, claim.criterion, source=claim.source, quote=claim.quote,
                          quoted=claim.quoted)
        view.read = set()
        try:
            claim.check(view, config, verdict)
            verdict.status = combine(verdict.comparisons)
            if verdict.status == NOT_TESTABLE:
                verdict.reason = "nothing to compare"
        except Untestable as exc:
            verdict.status, verdict.reason = NOT_TESTABLE, str(exc)
            verdict.numbers.clear()
            verdict.comparisons.clear()
        partial = [view.partial[k] for k in sorted(view.read) if k in view.partial]
        if partial and verdict.status != NOT_TESTABLE:
            verdict.coverage = "; ".join(filter(None, [verdict.coverage, *partial]))
        verdicts.append(verdict)
    return verdicts


def evaluate(tables: dict, confusion: dict | None, config: Config) -> list[Verdict]:
    """Every claim's verdict on a run's tables; `config` needs run.protocol and the report block."""
    return run_claims(View(tables, confusion), config)


def paper_view(results) -> View:
    """The paper's Tables I and II as a View; Table I's Average also as the S1 table's 3.5 s column
    and the S2 table's 4-step column (S1 fixes 4 steps, S2 3.5 s: the S3 point is on both curves)."""
    from fewshotgait.report.paper import as_tables
    from fewshotgait.report.tables import Table

    tables = as_tables(results)
    average = tables["s3_subjects"]
    seconds, steps = results.calibration_seconds, results.steps
    for key, column, x in (("s1", seconds, "calibration seconds"), ("s2", steps, "steps")):
        cells = {metric: {m: {column: row["Average"]} for m, row in by_method.items()}
                 for metric, by_method in average.cells.items()}
        tables[key] = Table(key, f"the paper's Table I Average as the {key.upper()} point", x, [column],
                            list(average.methods), cells)
    partial = {"s1": f"the paper's tables hold only the S1 point at {seconds:g} s (Table I's Average); its other"
                     " lengths are a figure",
               "s2": f"the paper's tables hold only the S2 point at {steps} steps (Table I's Average); its other"
                     " step counts are a figure"}
    return View(tables, None, partial)


def evaluate_on_paper(results) -> list[Verdict]:
    """Every claim on the paper's own tables (point comparisons: they print means only)."""
    config = Config(run=RunSettings(protocol=results.protocol),
                    report=ReportSettings(s2_calibration_seconds=float(results.calibration_seconds)))
    return run_claims(paper_view(results), config)


__all__ = ["CLAIMS", "Verdict", "evaluate", "evaluate_on_paper", "PASS", "FAIL", "NOT_DISTINGUISHABLE",
           "NOT_TESTABLE", "adjacent_share", "ALPHA", "MIN_EFFECT", "MARGIN"]
