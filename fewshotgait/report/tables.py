"""From records to the paper's tables, as plain data (rendered by report.console, .text and .html).

Within a held-out subject the records (one per trial, step count and repeat) are aggregated by
`report.aggregate` (docs/STATISTICS.md has the evidence for each reading):

- "per_condition" (the default): pooled within each condition unit (`condition_unit`: one per
  treadmill mode x angle x speed, its repeated trials pooled; one per stair trial), then the plain
  mean over the subject's units. The paper's design gives 25 units a subject (LW 3, RA 6, RD 6,
  SA 5, SD 5), and these weights reproduce all ten accuracy Averages of its Table I from its
  Table II to rounding (tests/test_paper_aggregation.py); the mean over modes does not.
- "mode_mean": pooled within each locomotion mode (below), then the plain mean over the modes the
  subject has, so that every mode weighs the same.
- "pooled": accuracy = correct / total over all of the subject's evaluation windows (the records'
  accuracies weighted by their window counts n), and the incline RMSE pooled over the same windows
  (sqrt of the n-weighted mean squared error). A per-mode cell pools within the mode (as do all
  three rules: within one mode "mode_mean" is "pooled").
- "per_task": the plain mean of the per-trial values (each trial weighs the same, so a short stair
  trial weighs as much as a 2-minute treadmill trial; a mean of RMSEs is never above the pooled one).

Across subjects: the mean and, by `report.interval`, a 95% percentile bootstrap over subjects (the
default: it stays inside the values' range, so accuracy intervals stay in [0, 1]), a Student-t
interval, or "paper": the paper's way (`unit_interval`), a t-interval over the pooled subject x
unit values, with the across-subject t-interval kept next to it (cell key "across_subjects"); only
the across-subject one speaks for new subjects.

Diverged points (fine-tuning past the bounds of fewshotgait.results.divergence) are scored as tune-lr scores them
(each metric's registered diverged score: accuracy 0, incline RMSE 90 deg) in every table, and counted: a cell holding any
carries "diverged" (how many points) and its table a note. Failed cells have no points to score;
they are listed by the reports. Per-subject cells: the subject's aggregate, with a bootstrap over its tasks and repeats
(resampling records, re-aggregating each draw) or the t half-width of their spread. The summary's
Wilcoxon p-values come with the smallest p n subjects allow and a Holm adjustment. Each table marks the best and
second-best method per column (incline RMSE: lower).
"""
from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np

from fewshotgait.config.sections import AGGREGATIONS, CONFUSION_WEIGHTINGS, ReportSettings
from fewshotgait.results.metrics import diverged_score, metric_names
from fewshotgait.results.metrics import metric as metric_of  # the tables' loops call their variable `metric`
from fewshotgait.results.records import Record
from fewshotgait.report import deployment
from fewshotgait.report.statistics import (
    BOOTSTRAP_RESAMPLES,
    BOOTSTRAP_SEED,
    INTERVAL_TEXT,
    across_interval,
    bootstrap_interval,
    holm,
    resampled_statistic,
    t_interval,
    wilcoxon_min_p,
    wilcoxon_p,
)


TREADMILL_MODES = ("LW", "RA", "RD")


@dataclass
class Table:
    key: str  # file stem, e.g. "s2"
    title: str
    column_title: str
    columns: list  # x values or subject / mode names
    methods: list[str]
    # cells[metric][method][column] = interval dict (mean, half_width, lo, hi, n)
    cells: dict = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    # values[metric][method][column] = {subject: that subject's aggregate}: what the claims' paired
    # tests read (not written to summary.json).
    values: dict = field(default_factory=dict)

    def ranks(self, metric: str, column) -> dict[str, int]:
        """1 for the best method in this column, 2 for the second (ties share a rank)."""
        values = {m: self.cells[metric][m].get(column, {}).get("mean") for m in self.methods}
        finite = sorted({round(v, 12) for v in values.values() if v is not None},
                        reverse=metric_of(metric).higher_is_better)
        return {m: finite.index(round(v, 12)) + 1 for m, v in values.items() if v is not None and
                finite.index(round(v, 12)) < 2}


def present_metrics(records) -> list[str]:
    """The registered metrics the records hold, in registry order (records written before a metric was
    registered lack it, and their tables go without it)."""
    held = set()
    for r in records:
        if r.get("metrics"):
            held |= set(r["metrics"])
    return [m for m in metric_names() if m in held]


def ok(records: list[Record]) -> list[Record]:
    return [r for r in records if r.get("status") == "ok"]


def scored(records: list[Record]) -> list[Record]:
    """The records a table averages: the ok ones, and every diverged point scored as the registry says (metrics.diverged_score)
    (flagged "diverged": True), with the mean window count of the ok records of its task (of its
    mode, of all, in that order of what exists) so that it weighs as a point of its trial would."""
    good = ok(records)
    counts: dict = defaultdict(list)
    for r in good:
        counts[("task", r["subject"], r["task"])].append(r["metrics"]["n"])
        counts[("mode", r["mode"])].append(r["metrics"]["n"])
        counts[("all",)].append(r["metrics"]["n"])
    out = []
    for r in records:
        if r.get("status") == "ok":
            out.append(r)
        elif r.get("status") == "diverged" and "steps" in r:
            keys = (("task", r["subject"], r["task"]), ("mode", r["mode"]), ("all",))
            n = next((float(np.mean(counts[k])) for k in keys if counts.get(k)), 1.0)
            out.append({**r, "metrics": {**diverged_score(), "n": n}, "diverged": True})
    return out


def condition_unit(record) -> str:
    """The condition unit a record belongs to: a treadmill trial (LW, RA, RD) without its repeat
    suffix, so that the repeats of one mode x angle x speed pool ("RA_5deg_0.9mps_1" and "_2" are
    "RA_5deg_0.9mps"); a stair trial (SA, SD) is its own unit. A task id without a trailing
    "_<number>" is its own unit."""
    task = str(record.get("task", ""))
    if record.get("mode") in TREADMILL_MODES:
        stem, sep, repeat = task.rpartition("_")
        if sep and stem and repeat.isdigit():
            return stem
    return task


def methods_in(records: list[dict]) -> list[str]:
    return list(dict.fromkeys(r["method"] for r in records))


AGGREGATION_TEXT = {
    "per_condition": "within a subject, pooled within each condition unit (a treadmill mode x angle x speed,"
                     " or a stair trial: accuracy = correct / total, RMSE over its windows), then the mean over"
                     " the units",
    "mode_mean": "within a subject, pooled within each locomotion mode (accuracy = correct / total, RMSE over"
                 " its windows), then the mean over the modes (each mode weighs the same)",
    "pooled": "within a subject, pooled over all its evaluation windows (accuracy = correct / total,"
              " RMSE over all windows)",
    "per_task": "within a subject, the mean of its per-trial values",
}


def subject_values(records, metric) -> dict[tuple[str, str], list[float]]:
    """(method, subject) -> every value of that subject (its tasks x repeats)."""
    out = defaultdict(list)
    for r in records:
        out[(r["method"], r["subject"])].append(r["metrics"][metric])
    return out


def aggregate(records, metric: str, how: str) -> float:
    """One subject's value of `metric` over `records` (module docstring: "per_condition",
    "mode_mean", "pooled" or "per_task")."""
    if how in ("mode_mean", "per_condition"):
        return float(np.mean(list(unit_values(records, metric, how).values())))
    values = np.array([r["metrics"][metric] for r in records], dtype=np.float64)
    if how == "per_task":
        return float(values.mean())
    if how != "pooled":
        raise ValueError(f"aggregate must be one of {AGGREGATIONS}, got {how!r}")
    n = np.array([r["metrics"]["n"] for r in records], dtype=np.float64)
    if metric_of(metric).pooled == "rms":  # an RMSE: pool the squared errors
        return float(np.sqrt((n * values ** 2).sum() / n.sum()))
    return float((n * values).sum() / n.sum())


def unit_values(records, metric, how: str = "per_condition") -> dict[str, float]:
    """unit -> the value pooled over its records: units are condition units ("per_condition") or
    locomotion modes ("mode_mean")."""
    key = condition_unit if how == "per_condition" else (lambda r: r["mode"])
    groups = defaultdict(list)
    for r in records:
        groups[key(r)].append(r)
    # In the records' order (not sorted): the mean over units must add in the order it always did.
    return {unit: aggregate(group, metric, "pooled") for unit, group in groups.items()}


def subject_aggregates(records, metric, how: str = "pooled") -> dict[tuple[str, str], float]:
    """(method, subject) -> that subject's aggregate over its records."""
    return {key: aggregate(group, metric, how) for key, group in sorted(subject_groups(records).items())}


def across_subjects(records, metric, how: str = "pooled", kind: str = "bootstrap") -> dict[str, dict]:
    """method -> interval (report.interval) across subjects of the per-subject aggregates; "paper":
    the unit interval (`unit_interval`) with the across-subject t-interval under "across_subjects".
    A cell holding diverged points says how many ("diverged")."""
    by_method = defaultdict(list)
    for (method, _), value in subject_aggregates(records, metric, how).items():
        by_method[method].append(value)
    out = {}
    for m, values in by_method.items():
        mine = [r for r in records if r["method"] == m]
        if kind == "paper":
            across = t_interval(values)
            out[m] = {**unit_interval(mine, metric, how, across["mean"]), "across_subjects": across}
        else:
            out[m] = across_interval(values, kind)
        diverged = sum(bool(r.get("diverged")) for r in mine)
        if diverged:
            out[m]["diverged"] = diverged
    return out


def unit_interval(records, metric, how: str, centre: float | None = None) -> dict:
    """The paper's interval: a Student-t 95% interval over the pooled subject x unit values.

    Every (subject, unit) pair gives one value (units: modes under "mode_mean", else condition
    units), pooled over its records; with N such values of standard
    deviation s (ddof 1) the half-width is t(0.975, N - 1) * s / sqrt(N). It is centred on `centre`
    (the table's across-subject mean; the mean of the N values when None), which is the same number
    when every subject has the same units, as in the paper's design. It treats the N values as
    independent, which they are not (units of one subject share the subject), so it is narrower
    than the across-subject interval: it describes these subjects' conditions, not new subjects."""
    units = "mode_mean" if how == "mode_mean" else "per_condition"  # the paper's units: conditions
    values = [v for group in subject_groups(records).values() for v in unit_values(group, metric, units).values()]
    interval = t_interval(values)
    if interval["mean"] is None or centre is None:
        return interval
    half = interval["half_width"]
    return {**interval, "mean": centre, "lo": centre - half, "hi": centre + half}


def subject_groups(records) -> dict[tuple[str, str], list]:
    groups = defaultdict(list)
    for r in records:
        groups[(r["method"], r["subject"])].append(r)
    return groups


def subject_value_map(records, metric, how) -> dict[str, dict[str, float]]:
    """method -> {subject: aggregate} (what Table.values holds for one column)."""
    out: dict = defaultdict(dict)
    for (method, subject), value in subject_aggregates(records, metric, how).items():
        out[method][subject] = value
    return dict(out)


def within_subject_bootstrap(records, metric, how: str) -> dict:
    """A subject's aggregate with a percentile bootstrap over its records (tasks x repeats);
    "mode_mean" resamples within each mode and "per_condition" within each condition unit (a
    stratified bootstrap), so every draw keeps the modes or units."""
    if how == "mode_mean" and len({r["mode"] for r in records}) > 1:
        return _stratified_bootstrap(records, metric, how)
    if how == "per_condition" and len({condition_unit(r) for r in records}) > 1:
        return _stratified_bootstrap(records, metric, how)
    values = [r["metrics"][metric] for r in records]
    pooled = how == "pooled"
    weights = [r["metrics"]["n"] for r in records] if pooled else None
    return bootstrap_interval(values, weights=weights, rms=pooled and metric_of(metric).pooled == "rms")


def _stratified_bootstrap(records, metric, how: str = "mode_mean") -> dict:
    keep = [r for r in records if np.isfinite(r["metrics"][metric])]
    centre = aggregate(keep, metric, how)
    stratum = (lambda r: r["mode"]) if how == "mode_mean" else condition_unit
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    per_mode = []
    for mode in sorted({stratum(r) for r in keep}):
        group = [r for r in keep if stratum(r) == mode]
        values = np.array([r["metrics"][metric] for r in group], dtype=np.float64)
        n = np.array([r["metrics"]["n"] for r in group], dtype=np.float64)
        idx = rng.integers(0, len(group), size=(BOOTSTRAP_RESAMPLES, len(group)))
        per_mode.append(resampled_statistic(values, n, metric_of(metric).pooled == "rms", idx))  # pooled within the mode
    draws = np.mean(per_mode, axis=0)
    lo, hi = np.quantile(draws, [0.025, 0.975])
    return {"mean": centre, "half_width": None, "lo": float(lo), "hi": float(hi), "n": len(keep)}


# Each report.interval (harness.config.INTERVAL_KINDS) in words, for captions and notes.
INTERVAL_NAMES = {**INTERVAL_TEXT, "paper": "the paper's unit interval (a 95% Student-t interval over the pooled"
                                            " subject x unit values)"}


def interval_note(kind: str) -> str:
    if kind == "paper":
        return ("Interval: the paper's, a 95% Student-t interval over the pooled subject x unit values (it does"
                " not speak for new subjects); the 95% Student-t interval across subjects is kept beside it.")
    return f"Interval: {INTERVAL_TEXT[kind]} across subjects."


def diverged_note(records) -> str:
    """'' when no point diverged; else how many points (and subjects) per method were scored as diverged."""
    counts: dict = defaultdict(lambda: [0, set()])
    for r in records:
        if r.get("diverged"):
            counts[r["method"]][0] += 1
            counts[r["method"]][1].add(r["subject"])
    if not counts:
        return ""
    parts = [f"{m} {n} point{'s' * (n != 1)} ({len(s)} subject{'s' * (len(s) != 1)})"
             for m, (n, s) in counts.items()]
    scores = " and ".join(dict.fromkeys(metric_of(m).diverged_note for m in metric_names()))
    return (f"Diverged points, scored as {scores} (as tune-lr scores them; a cell's 'diverged' counts them): "
            + ", ".join(parts) + ".")


def curve_table(records, key, title, x_field, fixed: dict, how: str = "pooled", kind: str = "bootstrap") -> Table | None:
    chosen = [r for r in scored(records) if all(r[k] == v for k, v in fixed.items())]
    xs = sorted({r[x_field] for r in chosen})
    if len(xs) < 2:
        return None
    methods = methods_in(chosen)
    table = Table(key, title, x_field.replace("_", " "), xs, methods)
    for metric in present_metrics(records):
        table.cells[metric] = {m: {} for m in methods}
        table.values[metric] = {m: {} for m in methods}
        for x in xs:
            at_x = [r for r in chosen if r[x_field] == x]
            for method, interval in across_subjects(at_x, metric, how, kind).items():
                table.cells[metric][method][x] = interval
            for method, by_subject in subject_value_map(at_x, metric, how).items():
                table.values[metric][method][x] = by_subject
    table.notes.append(f"Aggregation: {AGGREGATION_TEXT[how]}; then across subjects. {interval_note(kind)}")
    add_diverged_note(table, chosen)
    return table


def add_diverged_note(table: Table, records) -> None:
    note = diverged_note(records)
    if note:
        table.notes.append(note)


def point_records(records, calibration_seconds, steps):
    """The records of one grid point that a table averages (ok ones, and diverged ones scored)."""
    return [r for r in scored(records) if r["calibration_seconds"] == calibration_seconds and r["steps"] == steps]


def per_subject_cell(group, metric, how, kind, centre) -> dict:
    """A subject column's cell: the subject's aggregate with an interval over its own records."""
    if kind == "bootstrap":
        return within_subject_bootstrap(group, metric, how)
    if kind == "paper":  # over the subject's unit values
        return unit_interval(group, metric, how, centre)
    # The subject's aggregate, with the half-width of the spread over its tasks and repeats.
    interval = t_interval([r["metrics"][metric] for r in group])
    shift = centre - interval["mean"]
    return {**interval, "mean": centre, "lo": interval["lo"] + shift, "hi": interval["hi"] + shift}


SUBJECT_SPREAD = {"bootstrap": "a 95% percentile bootstrap over its tasks and repeats",
                  "t": "the t-interval half-width of the spread over its tasks and repeats",
                  "paper": "the t-interval over its unit values"}


def per_subject_table(records, calibration_seconds, steps, how: str = "pooled", kind: str = "bootstrap") -> Table | None:
    chosen = point_records(records, calibration_seconds, steps)
    if not chosen:
        return None
    subjects = sorted({r["subject"] for r in chosen})
    methods = methods_in(chosen)
    table = Table("s3_subjects", f"Per subject ({calibration_seconds:g} s calibration, {steps} steps)",
                  "subject", subjects + ["Average"], methods)
    groups = subject_groups(chosen)
    for metric in present_metrics(records):
        centres = subject_aggregates(chosen, metric, how)
        averages = across_subjects(chosen, metric, how, kind)
        table.cells[metric] = {m: {} for m in methods}
        for (m, s), group in groups.items():  # in the records' order, as before
            table.cells[metric][m][s] = per_subject_cell(group, metric, how, kind, centres[(m, s)])
            diverged = sum(bool(r.get("diverged")) for r in group)
            if diverged:
                table.cells[metric][m][s]["diverged"] = diverged
        for m in methods:
            table.cells[metric][m]["Average"] = averages[m]
        values = subject_value_map(chosen, metric, how)
        table.values[metric] = {m: {"Average": values[m], **{s: {s: v} for s, v in values[m].items()}}
                                for m in methods}
    table.notes.append(f"Aggregation: {AGGREGATION_TEXT[how]}. Subject columns: that value, with"
                       f" {SUBJECT_SPREAD[kind]}; Average: across subjects. {interval_note(kind)}")
    add_diverged_note(table, chosen)
    return table


def per_mode_table(records, calibration_seconds, steps, how: str = "pooled", kind: str = "bootstrap") -> Table | None:
    chosen = point_records(records, calibration_seconds, steps)
    if not chosen:
        return None
    from fewshotgait.data.schema import MODES

    modes = [m for m in MODES if any(r["mode"] == m for r in chosen)]
    methods = methods_in(chosen)
    table = Table("s3_modes", f"Per locomotion mode ({calibration_seconds:g} s calibration, {steps} steps)",
                  "mode", modes + ["Average"], methods)
    for metric in present_metrics(records):
        table.cells[metric] = {m: {} for m in methods}
        table.values[metric] = {m: {} for m in methods}
        for mode in modes:
            in_mode = [r for r in chosen if r["mode"] == mode]
            for method, interval in across_subjects(in_mode, metric, how, kind).items():
                table.cells[metric][method][mode] = interval
            for method, by_subject in subject_value_map(in_mode, metric, how).items():
                table.values[metric][method][mode] = by_subject
        for method, interval in across_subjects(chosen, metric, how, kind).items():
            table.cells[metric][method]["Average"] = interval
        for method, by_subject in subject_value_map(chosen, metric, how).items():
            table.values[metric][method]["Average"] = by_subject
    table.notes.append(f"Aggregation: {AGGREGATION_TEXT[how]}, within the mode for a mode column; then across"
                       f" subjects. {interval_note(kind)}")
    add_diverged_note(table, chosen)
    return table


def summary(records, calibration_seconds, steps, how: str = "pooled", kind: str = "bootstrap") -> dict | None:
    """Per method and metric: interval across subjects, and Wilcoxon p against the best method,
    Holm-adjusted over the metric's comparisons; `wilcoxon` says the smallest p that n subjects
    allow, and `notes` warns when it cannot reach 0.05."""
    chosen = point_records(records, calibration_seconds, steps)
    if not chosen:
        return None
    n = len({r["subject"] for r in chosen})
    min_p = wilcoxon_min_p(n)
    out = {"calibration_seconds": calibration_seconds, "steps": steps, "aggregate": how, "interval": kind,
           "wilcoxon": {"subjects": n, "min_p": min_p, "can_reach_0_05": min_p < 0.05}, "metrics": {}, "notes": [
               f"Wilcoxon signed-rank, two-sided, paired over {n} subjects: the smallest p it can give is"
               f" 2/2^{n} = {min_p:.3g}" + ("." if min_p < 0.05 else
                                         "; it cannot reach 0.05 with this many subjects, whatever the data."),
               "p (Holm): adjusted by Holm's step-down over the comparisons with the best, per metric."]}
    for metric in present_metrics(records):
        intervals = across_subjects(chosen, metric, how, kind)
        lower = not metric_of(metric).higher_is_better
        best = min(intervals, key=lambda m: intervals[m]["mean"] * (1 if lower else -1))
        values = subject_aggregates(chosen, metric, how)
        subjects = sorted({s for (_, s) in values})
        paired = {m: [values[(m, s)] for s in subjects if (m, s) in values] for m in intervals}
        raw = {m: None if m == best else
               wilcoxon_p(paired[m], paired[best]) if len(paired[m]) == len(paired[best]) else None
               for m in intervals}
        adjusted = holm(raw)
        out["metrics"][metric] = {
            "best": best,
            "methods": {m: {**intervals[m], "wilcoxon_p_vs_best": raw[m], "wilcoxon_p_holm": adjusted[m]}
                        for m in intervals}}
    return out


def confusion_matrices(records, calibration_seconds, steps, weighting: str = "windows") -> dict[str, list[list]]:
    """Gait-phase confusion per method at one point (report.confusion).

    "windows": raw counts summed over folds, tasks and repeats (the treadmill's windows dominate).
    "per_condition": weighted like the averages: each condition unit's counts (pooled over its
    records) normalised to sum 1, the mean over a subject's units, then the mean over subjects; a
    matrix of shares whose trace is the per_condition gait-phase accuracy. Diverged points have no
    predictions: they are left out here (`confusion_left_out` counts them)."""
    chosen = [r for r in point_records(records, calibration_seconds, steps) if not r.get("diverged")]
    if weighting == "windows":
        out: dict[str, np.ndarray] = {}
        for r in chosen:
            out[r["method"]] = out.get(r["method"], 0) + np.asarray(r["confusion"], dtype=np.int64)
        return {m: c.tolist() for m, c in out.items()}
    if weighting != "per_condition":
        raise ValueError(f"confusion must be one of {CONFUSION_WEIGHTINGS}, got {weighting!r}")
    units: dict = defaultdict(lambda: 0)
    for r in chosen:
        units[(r["method"], r["subject"], condition_unit(r))] = (units[(r["method"], r["subject"], condition_unit(r))]
                                                                 + np.asarray(r["confusion"], dtype=np.float64))
    per_subject: dict = defaultdict(list)
    for (method, subject, _), counts in units.items():
        total = counts.sum()
        if total > 0:
            per_subject[(method, subject)].append(counts / total)
    by_method: dict = defaultdict(list)
    for (method, _), shares in per_subject.items():
        by_method[method].append(np.mean(shares, axis=0))
    return {m: np.mean(v, axis=0).tolist() for m, v in by_method.items()}


def confusion_left_out(records, calibration_seconds, steps) -> dict[str, int]:
    """method -> diverged points at the confusion point (no predictions to count)."""
    out: dict[str, int] = {}
    for r in point_records(records, calibration_seconds, steps):
        if r.get("diverged"):
            out[r["method"]] = out.get(r["method"], 0) + 1
    return out


# What a confusion matrix's cells are, by report.confusion (the figure's and the console's caption).
CONFUSION_TEXT = {"windows": "counts summed over folds",
                  "per_condition": "normalised within each condition unit, then averaged over units and subjects"}


@dataclass
class ReportBundle:
    """Everything a run's report shows, as plain data: what `build` gives and every renderer reads."""

    tables: dict[str, Table]  # "s1", "s2", "s3_subjects", "s3_modes": those the records support
    aggregate: str  # report.aggregate: the within-subject rule
    interval: str  # report.interval: the across-subject interval
    summary: dict | None  # the S3 point's intervals and Wilcoxon tests (tables.summary); None without records there
    deployment: dict[str, dict]  # per method: the deployment cost (report.deployment.summarize)
    confusion: dict[str, list[list[float]]]  # per method: the gait-phase matrix at confusion_point
    confusion_point: dict  # {"calibration_seconds", "steps"}
    failed: list[Record]  # failed cells and diverged points, listed (diverged points are also scored)
    confusion_weighting: str = "windows"  # report.confusion: per_condition (normalised per unit) or windows
    confusion_left_out: dict[str, int] = field(default_factory=dict)  # per method: diverged points not in the matrix


def build(records: list[Record], settings: ReportSettings) -> ReportBundle:
    """Every table the records support, keyed by name, plus summary and confusion matrices, at the
    points a run's report settings (its config's `report` section) name. An older run folder's
    settings are read as its version wrote them (fewshotgait.config.upgrade: report.aggregate "pooled",
    report.interval "bootstrap", report.confusion "windows" where its manifest has none)."""
    how, kind, weighting = settings.aggregate, settings.interval, settings.confusion
    s1 = curve_table(records, "s1", f"S1 data efficiency ({settings.s1_steps} fine-tuning steps)",
                     "calibration_seconds", {"steps": settings.s1_steps}, how, kind)
    s2 = curve_table(records, "s2", f"S2 computation efficiency ({settings.s2_calibration_seconds:g} s calibration)",
                     "steps", {"calibration_seconds": settings.s2_calibration_seconds}, how, kind)
    subjects = per_subject_table(records, settings.s3_calibration_seconds, settings.s3_steps, how, kind)
    modes = per_mode_table(records, settings.s3_calibration_seconds, settings.s3_steps, how, kind)
    confusion_point = (settings.s2_calibration_seconds, settings.confusion_steps)
    return ReportBundle(
        tables={t.key: t for t in (s1, s2, subjects, modes) if t is not None},
        aggregate=how,
        interval=kind,
        summary=summary(records, settings.s3_calibration_seconds, settings.s3_steps, how, kind),
        deployment=deployment.summarize(records),
        confusion=confusion_matrices(records, *confusion_point, weighting),
        confusion_point={"calibration_seconds": settings.s2_calibration_seconds, "steps": settings.confusion_steps},
        failed=[r for r in records if r.get("status") != "ok"],
        confusion_weighting=weighting,
        confusion_left_out=confusion_left_out(records, *confusion_point),
    )


__all__ = ["Table", "ReportBundle", "build", "AGGREGATIONS", "present_metrics"]
