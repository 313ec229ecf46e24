"""From records to the paper's tables, as plain data (rendered by report.console, .text and .html).

Within a held-out subject the records (one per trial, step count and repeat) are aggregated by
`report.aggregate`:

- "mode_mean" (the default): pooled within each locomotion mode (below), then the plain mean over
  the modes the subject has, so that every mode weighs the same. The paper's tables imply it: for
  every method and output, its per-subject Average equals the mean of its five per-mode values,
  which window pooling cannot give when 98 % of a subject's windows are treadmill walking
  (docs/PROTOCOL.md, "How a subject's value is formed").
- "pooled": accuracy = correct / total over all of the subject's evaluation windows (the records'
  accuracies weighted by their window counts n), and the incline RMSE pooled over the same windows
  (sqrt of the n-weighted mean squared error). A per-mode cell pools within the mode (as do all
  three rules: within one mode "mode_mean" is "pooled").
- "per_task": the plain mean of the per-trial values (each trial weighs the same, so a short stair
  trial weighs as much as a 2-minute treadmill trial; a mean of RMSEs is never above the pooled one).

Across subjects: the mean and, by `report.interval`, a 95% percentile bootstrap over subjects (the
default: it stays inside the values' range, so accuracy intervals stay in [0, 1]) or a Student-t
interval. Per-subject cells: the subject's aggregate, with a bootstrap over its tasks and repeats
(resampling records, re-aggregating each draw) or the t half-width of their spread. The summary's
Wilcoxon p-values come with the smallest p n subjects allow and a Holm adjustment. Each table marks the best and
second-best method per column (incline RMSE: lower).
"""
from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np

from fewshotgait.harness.config import AGGREGATIONS
from fewshotgait.harness.metrics import LOWER_IS_BETTER, METRIC_TITLES, METRICS
from fewshotgait.harness.records import Record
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

    def ranks(self, metric: str, column) -> dict[str, int]:
        """1 for the best method in this column, 2 for the second (ties share a rank)."""
        values = {m: self.cells[metric][m].get(column, {}).get("mean") for m in self.methods}
        finite = sorted({round(v, 12) for v in values.values() if v is not None},
                        reverse=metric not in LOWER_IS_BETTER)
        return {m: finite.index(round(v, 12)) + 1 for m, v in values.items() if v is not None and
                finite.index(round(v, 12)) < 2}


def ok(records: list[Record]) -> list[Record]:
    return [r for r in records if r.get("status") == "ok"]


def methods_in(records: list[dict]) -> list[str]:
    return list(dict.fromkeys(r["method"] for r in records))


AGGREGATION_TEXT = {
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
    """One subject's value of `metric` over `records` (module docstring: "mode_mean", "pooled" or
    "per_task")."""
    if how == "mode_mean":
        by_mode = defaultdict(list)
        for r in records:
            by_mode[r["mode"]].append(r)
        return float(np.mean([aggregate(group, metric, "pooled") for group in by_mode.values()]))
    values = np.array([r["metrics"][metric] for r in records], dtype=np.float64)
    if how == "per_task":
        return float(values.mean())
    if how != "pooled":
        raise ValueError(f"aggregate must be one of {AGGREGATIONS}, got {how!r}")
    n = np.array([r["metrics"]["n"] for r in records], dtype=np.float64)
    if metric in LOWER_IS_BETTER:  # an RMSE: pool the squared errors
        return float(np.sqrt((n * values ** 2).sum() / n.sum()))
    return float((n * values).sum() / n.sum())


def subject_aggregates(records, metric, how: str = "pooled") -> dict[tuple[str, str], float]:
    """(method, subject) -> that subject's aggregate over its records."""
    groups = defaultdict(list)
    for r in records:
        groups[(r["method"], r["subject"])].append(r)
    return {key: aggregate(group, metric, how) for key, group in sorted(groups.items())}


def across_subjects(records, metric, how: str = "pooled", kind: str = "bootstrap") -> dict[str, dict]:
    """method -> interval (report.interval) across subjects of the per-subject aggregates."""
    by_method = defaultdict(list)
    for (method, _), value in subject_aggregates(records, metric, how).items():
        by_method[method].append(value)
    return {m: across_interval(v, kind) for m, v in by_method.items()}


def within_subject_bootstrap(records, metric, how: str) -> dict:
    """A subject's aggregate with a percentile bootstrap over its records (tasks x repeats);
    "mode_mean" resamples within each mode (a stratified bootstrap), so every draw keeps the modes."""
    if how == "mode_mean" and len({r["mode"] for r in records}) > 1:
        return _stratified_bootstrap(records, metric)
    values = [r["metrics"][metric] for r in records]
    pooled = how == "pooled"
    weights = [r["metrics"]["n"] for r in records] if pooled else None
    return bootstrap_interval(values, weights=weights, rms=pooled and metric in LOWER_IS_BETTER)


def _stratified_bootstrap(records, metric) -> dict:
    keep = [r for r in records if np.isfinite(r["metrics"][metric])]
    centre = aggregate(keep, metric, "mode_mean")
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    per_mode = []
    for mode in sorted({r["mode"] for r in keep}):
        group = [r for r in keep if r["mode"] == mode]
        values = np.array([r["metrics"][metric] for r in group], dtype=np.float64)
        n = np.array([r["metrics"]["n"] for r in group], dtype=np.float64)
        idx = rng.integers(0, len(group), size=(BOOTSTRAP_RESAMPLES, len(group)))
        per_mode.append(resampled_statistic(values, n, metric in LOWER_IS_BETTER, idx))  # pooled within the mode
    draws = np.mean(per_mode, axis=0)
    lo, hi = np.quantile(draws, [0.025, 0.975])
    return {"mean": centre, "half_width": None, "lo": float(lo), "hi": float(hi), "n": len(keep)}


def interval_note(kind: str) -> str:
    return f"Interval: {INTERVAL_TEXT[kind]} across subjects."


def curve_table(records, key, title, x_field, fixed: dict, how: str = "pooled", kind: str = "bootstrap") -> Table | None:
    chosen = [r for r in ok(records) if all(r[k] == v for k, v in fixed.items())]
    xs = sorted({r[x_field] for r in chosen})
    if len(xs) < 2:
        return None
    methods = methods_in(chosen)
    table = Table(key, title, x_field.replace("_", " "), xs, methods)
    for metric in METRICS:
        table.cells[metric] = {m: {} for m in methods}
        for x in xs:
            for method, interval in across_subjects([r for r in chosen if r[x_field] == x], metric, how,
                                                    kind).items():
                table.cells[metric][method][x] = interval
    table.notes.append(f"Aggregation: {AGGREGATION_TEXT[how]}; then across subjects. {interval_note(kind)}")
    return table


def point_records(records, calibration_seconds, steps):
    return [r for r in ok(records) if r["calibration_seconds"] == calibration_seconds and r["steps"] == steps]


def per_subject_table(records, calibration_seconds, steps, how: str = "pooled", kind: str = "bootstrap") -> Table | None:
    chosen = point_records(records, calibration_seconds, steps)
    if not chosen:
        return None
    subjects = sorted({r["subject"] for r in chosen})
    methods = methods_in(chosen)
    table = Table("s3_subjects", f"Per subject ({calibration_seconds:g} s calibration, {steps} steps)",
                  "subject", subjects + ["Average"], methods)
    for metric in METRICS:
        values = subject_values(chosen, metric)
        centres = subject_aggregates(chosen, metric, how)
        averages = across_subjects(chosen, metric, how, kind)
        table.cells[metric] = {m: {} for m in methods}
        for (m, s), spread in values.items():
            if kind == "bootstrap":
                table.cells[metric][m][s] = within_subject_bootstrap(
                    [r for r in chosen if (r["method"], r["subject"]) == (m, s)], metric, how)
                continue
            # The subject's aggregate, with the half-width of the spread over its tasks and repeats.
            interval = t_interval(spread)
            shift = centres[(m, s)] - interval["mean"]
            table.cells[metric][m][s] = {**interval, "mean": centres[(m, s)], "lo": interval["lo"] + shift,
                                         "hi": interval["hi"] + shift}
        for m in methods:
            table.cells[metric][m]["Average"] = averages[m]
    spread = ("a 95% percentile bootstrap over its tasks and repeats" if kind == "bootstrap" else
              "the t-interval half-width of the spread over its tasks and repeats")
    table.notes.append(f"Aggregation: {AGGREGATION_TEXT[how]}. Subject columns: that value, with {spread};"
                       f" Average: across subjects. {interval_note(kind)}")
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
    for metric in METRICS:
        table.cells[metric] = {m: {} for m in methods}
        for mode in modes:
            for method, interval in across_subjects([r for r in chosen if r["mode"] == mode], metric, how,
                                                    kind).items():
                table.cells[metric][method][mode] = interval
        for method, interval in across_subjects(chosen, metric, how, kind).items():
            table.cells[metric][method]["Average"] = interval
    table.notes.append(f"Aggregation: {AGGREGATION_TEXT[how]}, within the mode for a mode column; then across"
                       f" subjects. {interval_note(kind)}")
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
    for metric in METRICS:
        intervals = across_subjects(chosen, metric, how, kind)
        lower = metric in LOWER_IS_BETTER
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


def confusion_matrices(records, calibration_seconds, steps) -> dict[str, list[list[int]]]:
    """Raw gait-phase counts summed over folds, tasks and repeats, per method."""
    out: dict[str, np.ndarray] = {}
    for r in point_records(records, calibration_seconds, steps):
        out[r["method"]] = out.get(r["method"], 0) + np.asarray(r["confusion"], dtype=np.int64)
    return {m: c.tolist() for m, c in out.items()}


@dataclass
class ReportBundle:
    """Everything a run's report shows, as plain data: what `build` gives and every renderer reads."""

    tables: dict[str, Table]  # "s1", "s2", "s3_subjects", "s3_modes": those the records support
    aggregate: str  # report.aggregate: the within-subject rule
    interval: str  # report.interval: the across-subject interval
    summary: dict | None  # the S3 point's intervals and Wilcoxon tests (tables.summary); None without records there
    deployment: dict[str, dict]  # per method: the deployment cost (report.deployment.summarize)
    confusion: dict[str, list[list[int]]]  # per method: gait-phase counts at confusion_point
    confusion_point: dict  # {"calibration_seconds", "steps"}
    failed: list[Record]  # failed cells and diverged points: listed, never averaged in


def build(records: list[Record], settings: dict) -> ReportBundle:
    """Every table the records support, keyed by name, plus summary and confusion matrices, at the
    points a run's report settings (its config's `report` section) name.

    report.aggregate is absent in manifests written before it existed: those get "pooled", what they
    were reported with (records are the same either way; only the reduction over them differs)."""
    how = settings.get("aggregate", "pooled")
    kind = settings.get("interval", "bootstrap")  # absent in older manifests: the default
    s1 = curve_table(records, "s1", f"S1 data efficiency ({settings['s1_steps']} fine-tuning steps)",
                     "calibration_seconds", {"steps": settings["s1_steps"]}, how, kind)
    s2 = curve_table(records, "s2", f"S2 computation efficiency ({settings['s2_calibration_seconds']:g} s calibration)",
                     "steps", {"calibration_seconds": settings["s2_calibration_seconds"]}, how, kind)
    subjects = per_subject_table(records, settings["s3_calibration_seconds"], settings["s3_steps"], how, kind)
    modes = per_mode_table(records, settings["s3_calibration_seconds"], settings["s3_steps"], how, kind)
    return ReportBundle(
        tables={t.key: t for t in (s1, s2, subjects, modes) if t is not None},
        aggregate=how,
        interval=kind,
        summary=summary(records, settings["s3_calibration_seconds"], settings["s3_steps"], how, kind),
        deployment=deployment.summarize(records),
        confusion=confusion_matrices(records, settings["s2_calibration_seconds"], settings["confusion_steps"]),
        confusion_point={"calibration_seconds": settings["s2_calibration_seconds"], "steps": settings["confusion_steps"]},
        failed=[r for r in records if r.get("status") != "ok"],
    )


__all__ = ["Table", "ReportBundle", "build", "METRICS", "METRIC_TITLES", "AGGREGATIONS"]
