"""The paper's qualitative claims as named checks on a run's tables.

Each claim states the paper's sentence and the exact criterion used here. A check reads the run's
tables (fewshotgait.report.tables.build: "s1", "s2", "s3_subjects", "s3_modes", and the gait-phase
confusion counts) and returns pass, fail or not testable, with the numbers behind the verdict.
Only the paper's five methods take part (maml, ri, de, tl, sft); fomaml and plugins have no
paper claim. Means are compared as computed (not rounded); the numbers are printed with them.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from fewshotgait.data.schema import PHASES

PASS, FAIL, NOT_TESTABLE = "pass", "fail", "not testable"
BASELINES = ("ri", "de", "tl", "sft")
PRETRAINED = ("maml", "de", "tl", "sft")  # the paper's methods with a pre-training stage
SUPERVISED = ("de", "tl", "sft")
TREADMILL, STAIRS = ("LW", "RA", "RD"), ("SA", "SD")
OUTPUTS = ("phase_accuracy", "mode_accuracy", "incline_rmse")
SHORT = {"phase_accuracy": "phase", "mode_accuracy": "mode", "incline_rmse": "incline"}
RI_PHASE_BELOW = 0.5
RI_MODE_AT_LEAST = 0.95
S1_FROM_SECONDS = 2.5
S2_FROM_STEPS = 2
# With four phases in a cycle, two of the three wrong phases of any true phase are adjacent to it:
# errors spread evenly over the wrong phases would be 2/3 adjacent.
ADJACENT_CHANCE = 2 / 3


@dataclass
class Verdict:
    number: int
    claim: str  # the paper's claim, in short
    criterion: str  # exactly what is checked
    status: str = NOT_TESTABLE
    numbers: list[str] = field(default_factory=list)  # the values behind the verdict
    reason: str = ""  # why it failed or could not be tested

    def to_json(self) -> dict:
        return {"number": self.number, "claim": self.claim, "criterion": self.criterion, "status": self.status,
                "numbers": self.numbers, "reason": self.reason}


class Untestable(Exception):
    """The run lacks what the claim needs (a table, a method, a grid point)."""


def fmt(metric: str, value: float) -> str:
    return f"{value:.2f}" if metric == "incline_rmse" else f"{value:.3f}"


def better(metric: str, a: float, b: float, ties: bool) -> bool:
    """a better than b (or equal, with `ties`); incline RMSE: lower is better."""
    if ties and a == b:
        return True
    return a < b if metric == "incline_rmse" else a > b


TABLE_NAMES = {"s1": "S1 table", "s2": "S2 table", "s3_subjects": "S3 results", "s3_modes": "per-mode table"}


class View:
    """Means of a run's tables, raising Untestable for what is missing."""

    def __init__(self, tables: dict, confusion: dict | None = None):
        self.tables = tables
        self.confusion = confusion or {}

    def table(self, key: str):
        table = self.tables.get(key)
        if table is None:
            raise Untestable(f"the run has no {TABLE_NAMES.get(key, key)}")
        return table

    def mean(self, key: str, metric: str, method: str, column) -> float | None:
        cell = self.table(key).cells.get(metric, {}).get(method, {}).get(column)
        return None if not cell or cell.get("mean") is None else float(cell["mean"])

    def present(self, key: str, methods, column, metrics=OUTPUTS) -> list[str]:
        return [m for m in methods if all(self.mean(key, metric, m, column) is not None for metric in metrics)]

    def need(self, key: str, method: str, column, metrics=OUTPUTS) -> None:
        if not self.present(key, [method], column, metrics):
            where = "" if column == "Average" else f" at {column}"
            raise Untestable(f"the run has no {method} values in its {TABLE_NAMES.get(key, key)}{where}")


def listing(view: View, key: str, metric: str, methods, column) -> str:
    return f"{SHORT[metric]}: " + ", ".join(f"{m} {fmt(metric, view.mean(key, metric, m, column))}" for m in methods)


# ---------------------------------------------------------------------------------- the claims
def claim_1(view: View, config: dict, verdict: Verdict) -> bool:
    view.need("s3_subjects", "maml", "Average")
    others = view.present("s3_subjects", BASELINES, "Average")
    if not others:
        raise Untestable("no baseline (ri, de, tl, sft) in the run")
    ok = True
    for metric in OUTPUTS:
        maml = view.mean("s3_subjects", metric, "maml", "Average")
        ok &= all(better(metric, maml, view.mean("s3_subjects", metric, m, "Average"), ties=True) for m in others)
        verdict.numbers.append(listing(view, "s3_subjects", metric, ["maml", *others], "Average"))
    return ok


def claim_2(view: View, config: dict, verdict: Verdict) -> bool:
    table = view.table("s2")
    steps = [s for s in table.columns if s >= S2_FROM_STEPS]
    if not steps:
        raise Untestable(f"the S2 grid has no step count >= {S2_FROM_STEPS}")
    ok = True
    for step in steps:
        view.need("s2", "maml", step)
        others = view.present("s2", BASELINES, step)
        if not others:
            raise Untestable(f"no baseline (ri, de, tl, sft) in the S2 table at {step} steps")
        for metric in OUTPUTS:
            maml = view.mean("s2", metric, "maml", step)
            ok &= all(better(metric, maml, view.mean("s2", metric, m, step), ties=True) for m in others)
            verdict.numbers.append(f"{step} steps, " + listing(view, "s2", metric, ["maml", *others], step))
    seconds = config["report"]["s2_calibration_seconds"]
    if seconds != 3.5:
        verdict.numbers.append(f"(the run's S2 calibration is {seconds:g} s; the paper's 3.5 s)")
    return ok


def claim_3(view: View, config: dict, verdict: Verdict) -> bool:
    if config["run"]["protocol"] != "task":
        raise Untestable(f"protocol '{config['run']['protocol']}': RI's mode accuracy of the paper comes from the"
                         " task protocol, where each calibration set holds its trial's mode")
    view.need("s3_subjects", "ri", "Average", ("phase_accuracy", "mode_accuracy"))
    pretrained = view.present("s3_subjects", PRETRAINED, "Average", ("phase_accuracy",))
    if not pretrained:
        raise Untestable("no pre-trained method (maml, de, tl, sft) in the run")
    phase = view.mean("s3_subjects", "phase_accuracy", "ri", "Average")
    mode = view.mean("s3_subjects", "mode_accuracy", "ri", "Average")
    verdict.numbers.append(listing(view, "s3_subjects", "phase_accuracy", ["ri", *pretrained], "Average"))
    verdict.numbers.append(f"mode: ri {fmt('mode_accuracy', mode)}")
    return (phase < RI_PHASE_BELOW and mode >= RI_MODE_AT_LEAST
            and all(phase < view.mean("s3_subjects", "phase_accuracy", m, "Average") for m in pretrained))


def claim_4(view: View, config: dict, verdict: Verdict) -> bool:
    view.need("s3_subjects", "de", "Average", ("incline_rmse",))
    others = view.present("s3_subjects", ("maml", "ri", "tl", "sft"), "Average", ("incline_rmse",))
    if not others:
        raise Untestable("no other paper method in the run")
    de = view.mean("s3_subjects", "incline_rmse", "de", "Average")
    verdict.numbers.append(listing(view, "s3_subjects", "incline_rmse", ["de", *others], "Average"))
    return all(de >= view.mean("s3_subjects", "incline_rmse", m, "Average") for m in others)


def stair_gap(view: View, metric: str, method: str) -> float:
    """Mean over the stair modes minus mean over the treadmill modes, signed so that > 0 is worse on stairs."""
    def group(modes):
        return sum(view.mean("s3_modes", metric, method, mode) for mode in modes) / len(modes)

    gap = group(STAIRS) - group(TREADMILL)
    # Rounded off float noise (as tables.Table.ranks does), so equal mode means give a gap of exactly 0.
    return round(gap if metric == "incline_rmse" else -gap, 12) + 0.0


def claim_5(view: View, config: dict, verdict: Verdict) -> bool:
    metrics = ("phase_accuracy", "incline_rmse")
    table = view.table("s3_modes")
    missing = [m for m in TREADMILL + STAIRS if m not in table.columns]
    if missing:
        raise Untestable(f"the per-mode table has no {', '.join(missing)}")
    usable = [m for m in ("maml", *SUPERVISED)
              if all(view.mean("s3_modes", metric, m, mode) is not None
                     for metric in metrics for mode in TREADMILL + STAIRS)]
    if "maml" not in usable or len(usable) < 2:
        raise Untestable("needs maml and at least one of de, tl, sft in the per-mode table")
    ok = True
    for metric in metrics:
        gaps = {m: stair_gap(view, metric, m) for m in usable}
        supervised = [m for m in usable if m != "maml"]
        ok &= all(gaps[m] > 0 for m in supervised) and all(gaps["maml"] < gaps[m] for m in supervised)
        text = (lambda g: f"{g:+.2f} deg") if metric == "incline_rmse" else (lambda g: f"{g:+.3f}")
        verdict.numbers.append(f"{SHORT[metric]} stair gap: " + ", ".join(f"{m} {text(gaps[m])}" for m in usable))
    return ok


def claim_6(view: View, config: dict, verdict: Verdict) -> bool:
    table = view.table("s1")
    lengths = [s for s in table.columns if s >= S1_FROM_SECONDS]
    if not lengths:
        raise Untestable(f"the S1 grid has no calibration length >= {S1_FROM_SECONDS:g} s")
    ok = True
    for seconds in lengths:
        view.need("s1", "ri", seconds, ("mode_accuracy",))
        others = view.present("s1", SUPERVISED, seconds, ("mode_accuracy",))
        if not others:
            raise Untestable(f"none of de, tl, sft in the S1 table at {seconds:g} s")
        ri = view.mean("s1", "mode_accuracy", "ri", seconds)
        ok &= all(ri > view.mean("s1", "mode_accuracy", m, seconds) for m in others)
        verdict.numbers.append(f"{seconds:g} s, " + listing(view, "s1", "mode_accuracy", ["ri", *others], seconds))
    return ok


def claim_7(view: View, config: dict, verdict: Verdict) -> bool:
    metrics = ("mode_accuracy", "incline_rmse")
    for method in ("sft", "de"):
        view.need("s3_subjects", method, "Average", metrics)
    ok = True
    for metric in metrics:
        ok &= better(metric, view.mean("s3_subjects", metric, "sft", "Average"),
                     view.mean("s3_subjects", metric, "de", "Average"), ties=False)
        verdict.numbers.append(listing(view, "s3_subjects", metric, ["sft", "de"], "Average"))
    return ok


def adjacent_share(matrix) -> tuple[float | None, int]:
    """(share of errors between cyclically adjacent phases, number of errors); share None without errors."""
    n = len(PHASES)
    errors = adjacent = 0
    for i, row in enumerate(matrix):
        for j, count in enumerate(row):
            if i != j:
                errors += count
                adjacent += count if (i - j) % n in (1, n - 1) else 0
    return (adjacent / errors if errors else None), errors


def claim_8(view: View, config: dict, verdict: Verdict) -> bool:
    methods = [m for m in ("maml", *BASELINES) if m in view.confusion]
    if not methods:
        raise Untestable("the run has no gait-phase confusion counts at its confusion point")
    ok = True
    parts = []
    for method in methods:
        share, errors = adjacent_share(view.confusion[method])
        parts.append(f"{method} {'no errors' if share is None else f'{share:.1%}'} of {errors}")
        ok &= share is None or share > ADJACENT_CHANCE
    verdict.numbers.append("adjacent share of errors: " + ", ".join(parts))
    return ok


@dataclass(frozen=True)
class Claim:
    number: int
    claim: str
    criterion: str
    check: Callable[[View, dict, Verdict], bool]


CLAIMS = (
    Claim(1, "MAML has the best S3 average on all three outputs",
          "at the S3 point, MAML's across-subject mean is the highest gait-phase and mode accuracy and the lowest"
          " incline RMSE among the paper's methods in the run (RI, DE, TL, SFT); a tie counts as best", claim_1),
    Claim(2, "After 1-2 fine-tuning steps at 3.5 s, MAML beats every baseline on all three outputs (S2)",
          f"in the S2 table, at every step count >= {S2_FROM_STEPS} of the grid, MAML's mean is better than or"
          " equal to every baseline's (RI, DE, TL, SFT) on gait phase, mode and incline", claim_2),
    Claim(3, "RI's gait-phase accuracy is far below the pre-trained methods, while its mode accuracy is high"
             " (task protocol)",
          f"task protocol; at the S3 point, RI's gait-phase accuracy is < {RI_PHASE_BELOW:g} and below every"
          f" pre-trained method's (MAML, DE, TL, SFT), and its mode accuracy is >= {RI_MODE_AT_LEAST:g}", claim_3),
    Claim(4, "DE has the worst incline RMSE",
          "at the S3 point, no other paper method in the run has a higher incline RMSE than DE", claim_4),
    Claim(5, "DE, TL and SFT are worse on stairs (SA/SD) than on the treadmill (LW/RA/RD); MAML much less so",
          "per-mode table; stair gap = mean over SA, SD minus mean over LW, RA, RD of the mode means (signed so"
          " that > 0 is worse on stairs); for gait phase and for incline RMSE, every one of DE, TL, SFT has a gap"
          " > 0 and MAML's gap is smaller than each of theirs", claim_5),
    Claim(6, "From 2.5 s of calibration, RI beats DE, TL and SFT on mode accuracy (S1)",
          f"in the S1 table, at every calibration length >= {S1_FROM_SECONDS:g} s of the grid, RI's mode accuracy"
          " is above each of DE's, TL's and SFT's", claim_6),
    Claim(7, "SFT beats DE on mode accuracy and incline RMSE",
          "at the S3 point, SFT's mode accuracy is above DE's and its incline RMSE below DE's", claim_7),
    Claim(8, "Gait-phase errors sit mostly between adjacent phases (G1-G2-G3-G4-G1 is a cycle)",
          "gait-phase confusion counts at the confusion point: for every paper method, errors between adjacent"
          f" phases are more than {ADJACENT_CHANCE:.0%} of its errors (the share if errors fell evenly on the"
          " three wrong phases)", claim_8),
)


def evaluate(tables: dict, confusion: dict | None, config: dict) -> list[Verdict]:
    """Every claim's verdict; `config` needs run.protocol and the report block."""
    view = View(tables, confusion)
    verdicts = []
    for claim in CLAIMS:
        verdict = Verdict(claim.number, claim.claim, claim.criterion)
        try:
            verdict.status = PASS if claim.check(view, config, verdict) else FAIL
        except Untestable as exc:
            verdict.status, verdict.reason = NOT_TESTABLE, str(exc)
            verdict.numbers.clear()
        verdicts.append(verdict)
    return verdicts


__all__ = ["CLAIMS", "Verdict", "evaluate", "PASS", "FAIL", "NOT_TESTABLE", "adjacent_share"]
