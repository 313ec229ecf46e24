"""Aggregating records: within a held-out subject (report.aggregate), across subjects (report.interval),
and how a diverged point is scored; the tables (fewshotgait.report.tables) are built from these.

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
"""
from __future__ import annotations

from collections import defaultdict

import numpy as np

from fewshotgait.config.sections import AGGREGATIONS
from fewshotgait.results.metrics import diverged_score, metric_names
from fewshotgait.results.metrics import metric as metric_of
from fewshotgait.results.records import Record
from fewshotgait.report.statistics import (
    BOOTSTRAP_RESAMPLES,
    BOOTSTRAP_SEED,
    INTERVAL_TEXT,
    across_interval,
    bootstrap_interval,
    resampled_statistic,
    t_interval,
)

TREADMILL_MODES = ("LW", "RA", "RD")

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
    # One mode or one condition unit: "mode_mean" and "per_condition" pool within it, as aggregate()
    # does. (Until 2026-12-24 only "pooled" did: a subject of one unit, such as IPOL's level-walking
    # trials, read the plain mean over its trials in its column while the Average pooled them, so on
    # IPOL the subject columns averaged 0.872 for MAML and their Average read 0.856.)
    pooled = how != "per_task"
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

def point_records(records, calibration_seconds, steps):
    """The records of one grid point that a table averages (ok ones, and diverged ones scored)."""
    return [r for r in scored(records) if r["calibration_seconds"] == calibration_seconds and r["steps"] == steps]
