"""Learning-rate selection by Bayesian optimisation (`fewshotgait tune-lr`).

The procedure (docs/PROTOCOL.md: learning rates are tuned on validation subjects taken from the training
subjects of the fold, never on the held-out subject):

- Search space: x = log10(lr) over the method's declared `tunable` range (default 1e-7 .. 1e-1).
- Probes, `tune.budget` in all. The first `tune.initial_points` are stratified random: the range is
  cut into that many equal slices, visited in a seeded random order, one uniform draw in each (a
  budget below initial_points probes only the first slices of that order). Every later probe
  maximises Expected Improvement (xi = `tune.xi`) under bayes_opt's Gaussian process (Matern 5/2,
  normalised targets, length scale bounded to 0.2..20 decades) fitted on every probe so far. A
  suggestion within 1e-3 decades of an earlier probe is replaced by a uniform random draw: the
  objective is deterministic, so a repeat teaches nothing. A probe's location depends only on
  (seed, its index, the probes before it), so a resumed search probes exactly what an
  uninterrupted one would have.
- Objective of one lr. Outer folds: the first `tune.outer_folds` of run.folds (0: all of them). For
  each, `tune.validation_subjects` validation subjects are drawn (seeded) from the fold's training
  subjects; each gives an inner fold whose pre-training uses the remaining training subjects only
  (neither the outer held-out subject nor the validation subject). The method is adapted with lr on
  the validation subject's calibration sets at the suite's S3 point (report.s3_calibration_seconds,
  report.s3_steps, run.protocol, `tune.repeats` calibration draws) and scored on its evaluation
  windows. Metrics are averaged within an inner fold, then across inner folds, and
      objective = (phase accuracy + mode accuracy) / 2 - tune.incline_weight * min(RMSE_deg, 90)
  (a NaN RMSE counts as 90; a point whose predictions diverged scores accuracy 0 and RMSE 90). The
  outer held-out subject's windows never enter it.
- Cost: inner pre-trainings go through Harness.pretrained, cached in <out>/artifacts by the hash of
  their inputs (Harness.pretrain_key), so a new lr only adapts and scores.
- Output folder (default results/tune-<suite>-<method>-<UTC time>: results.default_out): manifest.json,
  probes-<m>.jsonl (one JSON line per probe; the file is replaced atomically after each probe),
  probes-<m>.md, tuned-<m>.json, tune-<m>.png, artifacts/. Re-running on the same folder resumes:
  the logged probes are replayed into the optimiser and the budget continues.
- Registration: tuned-<m>.json is also written to <tuned dir>/<suite>-<m>.json, where `run` finds
  it (fewshotgait.harness.tuned_lrs: the tuned dir, when a registered value applies, and the precedence).
"""
from __future__ import annotations

import contextlib
import copy
import json
import math
import os
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fewshotgait.data.datasets import dataset_for
from fewshotgait.data.windows import Fold
from fewshotgait.errors import ConfigError, FewShotGaitError
from fewshotgait.harness.cells import Harness, derive_seed
from fewshotgait.harness.config import for_hashing
from fewshotgait.harness.metrics import METRICS
from fewshotgait.harness.run_folder import SCHEMA_VERSION, RunFolder, provenance, stable_hash, utc_now
from fewshotgait.harness.tuned_lrs import tuned_path
from fewshotgait.report.tables import DIVERGED_SCORE, RMSE_CAP
from fewshotgait.util.atomic import atomic_write_text
from fewshotgait.util.progress import Progress

# RMSE_CAP: degrees, the most an incline RMSE may cost; DIVERGED_SCORE: what a diverged point scores.
DUPLICATE_DECADES = 1e-3
PARAM = "log10_lr"
ACQUISITION = "expected improvement"
LENGTH_SCALE = (0.2, 20.0)  # decades of lr: bounds on the Gaussian process's length scale


# ------------------------------------------------------------------------------------ the search
@dataclass
class Probe:
    index: int
    log10_lr: float
    objective: float
    kind: str  # "random", "guided", or "random (repeat suggested)"
    metrics: dict = field(default_factory=dict)
    folds: list = field(default_factory=list)  # per inner fold: outer, validation, metrics
    seconds: float = 0.0

    @property
    def lr(self) -> float:
        return 10.0 ** self.log10_lr

    def to_json(self) -> dict:
        return {"index": self.index, "kind": self.kind, "lr": self.lr, "log10_lr": self.log10_lr,
                "objective": self.objective, "metrics": finite(self.metrics), "folds": finite(self.folds),
                "seconds": round(self.seconds, 3)}

    @classmethod
    def from_json(cls, d: dict) -> Probe:
        return cls(int(d["index"]), float(d["log10_lr"]), float(d["objective"]), d["kind"], d.get("metrics", {}),
                   d.get("folds", []), float(d.get("seconds", 0.0)))


def finite(obj):
    """NaN and infinities as None (strict JSON)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: finite(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [finite(v) for v in obj]
    return obj


def make_optimizer(history: Iterable[Probe], bounds: tuple[float, float], seed: int, xi: float):
    """A bayes_opt optimiser over log10(lr) with every probe of `history` registered."""
    from bayes_opt import BayesianOptimization
    from bayes_opt.acquisition import ExpectedImprovement
    from sklearn.gaussian_process.kernels import Matern

    optimizer = BayesianOptimization(f=None, pbounds={PARAM: tuple(bounds)},
                                     acquisition_function=ExpectedImprovement(xi=xi),
                                     random_state=seed % 2**32, verbose=0, allow_duplicate_points=True)
    # bayes_opt's kernel (Matern 5/2) with its length scale kept to LENGTH_SCALE decades: with few
    # probes the unbounded fit collapses to a tiny length scale, a flat posterior, and EI then just
    # re-suggests the best probe.
    optimizer.set_gp_params(kernel=Matern(nu=2.5, length_scale=1.0, length_scale_bounds=LENGTH_SCALE))
    for probe in history:
        optimizer.register(params={PARAM: probe.log10_lr}, target=probe.objective)
    return optimizer


def next_point(history: list[Probe], bounds: tuple[float, float], index: int, initial_points: int, seed: int,
               xi: float) -> tuple[float, str]:
    """Where probe `index` goes, given the probes before it (a pure function: resuming replays it)."""
    lo, hi = bounds
    if index < initial_points:
        order = np.random.default_rng(derive_seed(seed, "strata", initial_points)).permutation(initial_points)
        u = np.random.default_rng(derive_seed(seed, "initial", index)).random()
        return float(lo + (order[index] + u) * (hi - lo) / initial_points), "random"
    x = float(make_optimizer(history, bounds, derive_seed(seed, "guided", index), xi).suggest()[PARAM])
    if min(abs(x - p.log10_lr) for p in history) < DUPLICATE_DECADES:
        u = np.random.default_rng(derive_seed(seed, "repeat", index)).random()
        return float(lo + u * (hi - lo)), "random (repeat suggested)"
    return min(max(x, lo), hi), "guided"


def search(objective: Callable[[float], float | tuple[float, dict]], bounds: tuple[float, float], budget: int,
           initial_points: int, seed: int, xi: float = 0.01, history: Iterable[Probe] = (),
           on_probe: Callable[[Probe], None] | None = None) -> list[Probe]:
    """Maximise objective(log10_lr) over `bounds` in `budget` probes, continuing from `history`.

    `objective` returns the value, or (value, {"metrics": ..., "folds": ...}). Probes already in
    `history` are replayed (not evaluated again); at most `budget` are returned.
    """
    probes = list(history)[:budget]
    for i, probe in enumerate(probes):
        if probe.index != i:
            raise FewShotGaitError(f"probe log out of order: probe {probe.index} at position {i}")
    while len(probes) < budget:
        index = len(probes)
        x, kind = next_point(probes, bounds, index, initial_points, seed, xi)
        started = time.perf_counter()
        result = objective(x)
        value, details = result if isinstance(result, tuple) else (result, {})
        if not math.isfinite(value):
            raise ValueError(f"objective at log10(lr)={x:.4f} is {value}; it must be finite")
        probe = Probe(index, x, float(value), kind, details.get("metrics", {}), details.get("folds", []),
                      time.perf_counter() - started)
        probes.append(probe)
        if on_probe is not None:
            on_probe(probe)
    return probes


def best_probe(probes: list[Probe]) -> Probe:
    return max(probes, key=lambda p: (p.objective, -p.index))


def surrogate(probes: list[Probe], bounds: tuple[float, float], xi: float, points: int = 200):
    """The Gaussian process posterior (x, mean, std) fitted on every probe, for the figure."""
    optimizer = make_optimizer(probes, bounds, 0, xi)
    xs = np.linspace(bounds[0], bounds[1], points)
    mean, std = optimizer.predict([{PARAM: float(x)} for x in xs], return_std=True)
    return xs, np.asarray(mean), np.asarray(std)


# --------------------------------------------------------------------------------- the objective
def objective_value(metrics: dict, incline_weight: float) -> float:
    rmse = metrics.get("incline_rmse")
    rmse = RMSE_CAP if rmse is None or not math.isfinite(rmse) else min(rmse, RMSE_CAP)
    return (metrics["phase_accuracy"] + metrics["mode_accuracy"]) / 2 - incline_weight * rmse


def objective_text(config: dict) -> str:
    report, tune = config["report"], config["tune"]
    text = (f"mean of gait-phase and mode accuracy at {report['s3_calibration_seconds']:g} s calibration,"
            f" {report['s3_steps']} steps ({config['run']['protocol']} protocol), on inner validation subjects")
    if tune["incline_weight"]:
        text += f", minus {tune['incline_weight']:g} x incline RMSE (deg, capped at {RMSE_CAP:g})"
    return text


@dataclass(frozen=True)
class InnerFold:
    outer: str  # the outer held-out subject (never used here)
    fold: Fold  # held_out = the validation subject; train_subjects = the rest of the outer training set


def tuning_config(config: dict) -> dict:
    """The suite's configuration reduced to the S3 point, for the tuning harness."""
    tuned = copy.deepcopy(config)
    tuned["grid"] = {"calibration_seconds": [float(config["report"]["s3_calibration_seconds"])],
                     "steps": [int(config["report"]["s3_steps"])]}
    tuned["run"]["repeats"] = config["tune"]["repeats"]
    return tuned


def inner_folds(harness: Harness) -> list[InnerFold]:
    tune = harness.config["tune"]
    outer = harness.folds
    if tune["outer_folds"] > len(outer):
        raise ConfigError(f"tune.outer_folds={tune['outer_folds']} but the suite has {len(outer)} folds")
    chosen = outer if tune["outer_folds"] == 0 else outer[:tune["outer_folds"]]
    folds = []
    for fold in chosen:
        train = list(fold.train_subjects)
        k = tune["validation_subjects"]
        if k > len(train) - 1:
            raise ConfigError(f"tune.validation_subjects={k}, but outer fold {fold.held_out} has {len(train)} training"
                              " subjects and at least one must remain for pre-training")
        rng = np.random.default_rng(derive_seed(harness.seed, "tune-validation", fold.held_out))
        order = rng.permutation(len(train))
        for i in sorted(order[:k]):
            folds.append(InnerFold(fold.held_out, Fold(train[i], tuple(s for s in train if s != train[i]))))
    return folds


def check_points(harness: Harness, folds: list[InnerFold]) -> None:
    for item in folds:
        if not harness.points(item.fold, 0)[0]:
            raise ConfigError(f"validation subject {item.fold.held_out}: no trial is long enough for"
                              f" {harness.config['grid']['calibration_seconds'][0]:g} s of calibration plus"
                              f" {harness.config['run']['min_evaluation_seconds']:g} s of evaluation")


def point_values(record: dict) -> dict:
    """A record's metrics; a point whose predictions diverged (no metrics) scores accuracy 0, RMSE 90."""
    if record.get("status", "ok") == "ok" and record.get("metrics"):
        return record["metrics"]
    return dict(DIVERGED_SCORE)


def score(harness: Harness, method, name: str, folds: list[InnerFold], lr: float) -> tuple[float, dict]:
    """The objective of one value: adapt and score on every inner fold's validation subject.

    tune.parameter = "lr": `lr` is the fine-tuning lr. "inner_lr" (MAML, FOMAML): `lr` is alpha, the
    method is meta-trained at it on each inner fold (tune.meta_epochs, if > 0, replaces the suite's
    meta-epochs inside tuning), and it fine-tunes at alpha unless `<name>.lr` is set. A validation
    subject's metrics are aggregated as report.aggregate says (pooled by default)."""
    tune = harness.config["tune"]
    per_fold = []
    with tuned_setting(harness, method, tune, lr):
        for item in folds:
            pretrained = harness.pretrained(method, item.fold)
            records = [r for repeat in range(tune["repeats"])
                       for r in harness.evaluate_cell(method, name, pretrained, item.fold, repeat,
                                                      lr=lr if tune["parameter"] == "lr" else None)]
            metrics = fold_metrics(records, harness.config["report"]["aggregate"])
            per_fold.append({"outer": item.outer, "validation": item.fold.held_out, "points": len(records),
                             "diverged": sum(r.get("status", "ok") != "ok" for r in records), **metrics})
    metrics = {m: float(np.mean([f[m] for f in per_fold])) for m in METRICS}
    return objective_value(metrics, tune["incline_weight"]), {"metrics": metrics, "folds": per_fold}


def fold_metrics(records: list[dict], how: str) -> dict:
    """One validation subject's metrics over its records (a diverged point counts as accuracy 0 and RMSE
    90, with the mean window count of the others)."""
    from fewshotgait.report.tables import aggregate

    counts = [r["metrics"]["n"] for r in records if r.get("metrics")]
    fill = float(np.mean(counts)) if counts else 1.0
    filled = [{"mode": r.get("mode"), "task": r.get("task"), "metrics": {**point_values(r), "n": (r.get("metrics") or {}).get("n", fill)}}
              for r in records]
    return {m: aggregate(filled, m, how) for m in METRICS}


@contextlib.contextmanager
def tuned_setting(harness: Harness, method, tune: dict, value: float):
    """For tune.parameter = "inner_lr": the harness's config holds the probe's alpha (and the tuning
    meta-epochs) while the probe runs; pre-training artifacts are keyed by them, so each probe
    meta-trains once per inner fold and a resumed tuning reuses it."""
    if tune["parameter"] == "lr":
        yield
        return
    section = harness.config[method.settings_section]
    saved = dict(section)
    section[tune["parameter"]] = float(value)
    if tune["meta_epochs"] > 0 and "meta_epochs" in section:
        section["meta_epochs"] = tune["meta_epochs"]
    try:
        yield
    finally:
        section.clear()
        section.update(saved)


# ----------------------------------------------------------------------------------- the command
@dataclass
class TuneResult:
    method: str
    probes: list[Probe]
    best: Probe
    replayed: int
    evaluated: int
    seconds: float
    default_lr: float
    objective: str
    files: dict  # json, registered, figure, log, table


def methods_to_tune(config: dict, registry: dict, method: str) -> list[str]:
    from fewshotgait.harness.registry import get_method

    if method == "all":  # broken plugins and methods without fine-tuning are left out
        names = [n for n in config["run"]["methods"]
                 if registry[n].method is not None and registry[n].method.fine_tunes]
        if config["tune"]["parameter"] == "inner_lr":  # only the methods that have an alpha
            names = [n for n in names if "inner_lr" in config.get(registry[n].method.settings_section, {})]
        if not names:
            raise ConfigError(f"no method of run.methods ({', '.join(config['run']['methods'])}) fine-tunes;"
                              " nothing to tune")
        return names
    entry = registry.get(method)
    if config["tune"]["parameter"] == "inner_lr" and entry is not None and entry.method is not None and \
            "inner_lr" not in config.get(entry.method.settings_section, {}):
        raise ConfigError(f"tune.parameter = 'inner_lr': method {method!r} has no inner_lr to tune"
                          " (only MAML-style methods do)")
    if not get_method(method, registry).fine_tunes:
        tunable = ", ".join(n for n, e in registry.items() if e.method is not None and e.method.fine_tunes)
        raise ConfigError(f"method {method!r} does not fine-tune, so it has no learning rate to tune"
                          f" (tunable: {tunable})")
    return [method]


def probe_key(config: dict, fingerprint: str, name: str, entry) -> str:
    """What a probe's value depends on: everything but the budget (so a larger budget resumes)."""
    hashed = for_hashing(config)
    for key in ("budget", "use_tuned"):
        hashed["tune"].pop(key, None)
    for section, key in (("run", "methods"), ("suite", "description")):
        hashed[section].pop(key, None)
    return stable_hash({"config": hashed, "data": fingerprint, "method": name, "version": entry.version,
                        "package": entry.package, "tunable": list(entry.method.tunable), "schema": SCHEMA_VERSION})


def read_probes(path: Path, key: str, force: bool) -> list[Probe]:
    if not path.is_file():
        return []
    lines = path.read_text(encoding="utf-8").splitlines()
    probes = []
    for number, line in enumerate(lines, 1):
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            if number == len(lines):
                break  # a torn last line (the log is replaced atomically, so only a hand edit makes one)
            raise FewShotGaitError(f"{path}:{number}: not valid JSON") from None
        if record.get("key") != key:
            if force:
                return []
            raise FewShotGaitError(f"{path}: probes of another configuration (key {record.get('key')} != {key});"
                                   " use another --out or --force")
        probes.append(Probe.from_json(record))
    return probes


def write_probes(path: Path, probes: list[Probe], key: str) -> None:
    atomic_write_text(path, "".join(json.dumps({**p.to_json(), "key": key}, sort_keys=True) + "\n" for p in probes))


def tune(config: dict, registry: dict, method: str, out: str | os.PathLike, tuned: str | os.PathLike | None = None,
         force: bool = False, progress: Progress | None = None) -> list[TuneResult]:
    """Tune `method` ('all': every fine-tuning method of run.methods); write and register the results."""
    names = methods_to_tune(config, registry, method)  # refuses DE before any data is loaded
    progress = progress or Progress()
    skipped = [n for n in config["run"]["methods"] if n not in names] if method == "all" else []
    if skipped:
        progress.log(f"tune-lr all: {', '.join(names)} (not {', '.join(skipped)}: no fine-tuning lr, or broken)")
    out = Path(out)
    harness = Harness(tuning_config(config), registry, dataset_for(config), RunFolder(out), progress)
    folds = inner_folds(harness)
    check_points(harness, folds)
    with harness.folder.lock("tune-lr"), progress:  # one writer per tuning folder
        try:
            (out / "artifacts").mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise FewShotGaitError(f"{out}: cannot write the tuning folder ({exc.strerror})") from None
        harness.folder.write_manifest(manifest(harness, names, folds))
        return [tune_method(harness, registry, name, folds, out, tuned, force, progress) for name in names]


def manifest(harness: Harness, names: list[str], folds: list[InnerFold]) -> dict:
    return {"kind": "tune-lr", **provenance(),
            "suite": harness.config["suite"]["name"], "config": harness.config,
            "methods": {n: {"package": harness.registry[n].package, "version": harness.registry[n].version}
                        for n in names},
            "data": {"name": harness.dataset.name, "fingerprint": harness.fingerprint},
            "inner_folds": [{"outer": f.outer, "validation": f.fold.held_out, "train": list(f.fold.train_subjects)}
                            for f in folds]}


def tune_method(harness: Harness, registry: dict, name: str, folds: list[InnerFold], out: Path, tuned,
                force: bool, progress: Progress) -> TuneResult:
    entry = registry[name]
    method = entry.method
    settings = harness.config["tune"]
    budget = settings["budget"]
    bounds = (math.log10(method.tunable[0]), math.log10(method.tunable[1]))
    seed = derive_seed(harness.seed, "tune", name)
    key = probe_key(harness.config, harness.fingerprint, name, entry)
    log = out / f"probes-{name}.jsonl"
    logged = read_probes(log, key, force)
    replayed = min(len(logged), budget)
    if logged:
        progress.log(f"resuming {name}: {replayed} of {budget} probes replayed from {log}"
                     + (f" ({len(logged) - budget} more logged, beyond the budget)" if len(logged) > budget else ""))
    progress.start_cells(budget - replayed, budget - replayed)
    all_probes = list(logged)

    def objective(x: float):
        progress.cell(f"{name} probe {len(all_probes) + 1}/{budget}: lr {10 ** x:.3g}")
        return score(harness, method, name, folds, 10.0 ** x)

    def on_probe(probe: Probe) -> None:
        all_probes.append(probe)
        write_probes(log, all_probes, key)
        progress.cell_done()
        progress.log(f"{name} probe {probe.index + 1}/{budget} ({probe.kind}): lr {probe.lr:.3g}"
                     f" objective {probe.objective:.4f} ({probe.seconds:.1f} s)")

    started = time.perf_counter()
    probes = search(objective, bounds, budget, settings["initial_points"], seed, settings["xi"], logged, on_probe)
    best = best_probe(probes)
    result = TuneResult(name, probes, best, replayed, len(probes) - replayed, time.perf_counter() - started,
                        float(method.default_lr), objective_text(harness.config), {})
    document = {
        "schema_version": SCHEMA_VERSION, "kind": "fewshotgait tuned learning rate",
        "suite": harness.config["suite"]["name"], "method": name, "method_package": entry.package,
        "method_version": entry.version, "data": {"name": harness.dataset.name, "fingerprint": harness.fingerprint},
        "lr": best.lr, "log10_lr": best.log10_lr, "objective": best.objective, "metrics": finite(best.metrics),
        # What "lr" is: the fine-tuning lr, or (MAML) the inner step size alpha that `run` meta-trains at.
        "parameter": settings["parameter"],
        "default_lr": float(method.default_lr), "objective_definition": result.objective,
        "search": {"range": list(method.tunable), "budget": budget, "initial_points": settings["initial_points"],
                   "acquisition": ACQUISITION, "xi": settings["xi"], "seed": seed},
        "inner_folds": [{"outer": f.outer, "validation": f.fold.held_out, "train": list(f.fold.train_subjects)}
                        for f in folds],
        "tune": settings, "key": key, "folder": str(out),
        "created_utc": utc_now(),
        "probes": [p.to_json() for p in probes],
    }
    text = json.dumps(document, indent=2) + "\n"
    files = {"log": log, "json": out / f"tuned-{name}.json", "table": out / f"probes-{name}.md",
             "figure": out / f"tune-{name}.png", "registered": tuned_path(tuned, harness.config["suite"]["name"], name)}
    atomic_write_text(files["json"], text)
    atomic_write_text(files["table"], markdown_table(result) + "\n")
    try:
        files["registered"].parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(files["registered"], text)
    except OSError as exc:
        raise FewShotGaitError(f"{files['registered']}: cannot register the tuned lr ({exc.strerror})") from None
    from fewshotgait.report.plots import plot_tuning

    curve = surrogate(probes, bounds, settings["xi"])
    plot_tuning([p.to_json() for p in probes], best.index, files["figure"], bounds, curve,
                title=f"{harness.config['suite']['name']} / {name}: tuned lr {best.lr:.3g}"
                      f" (default {method.default_lr:g})",
                y_label="objective (" + result.objective.split(" at ")[0] + ")")
    result.files = files
    return result


# ------------------------------------------------------------------------------------ the tables
COLUMNS = ("#", "kind", "lr", "log10 lr", "objective", "phase acc", "mode acc", "incline RMSE", "s")


def probe_rows(result: TuneResult) -> list[list[str]]:
    rows = []
    for p in result.probes:
        m = p.metrics
        rmse = m.get("incline_rmse")
        rows.append([f"{p.index + 1}{' *' if p is result.best else ''}", p.kind, f"{p.lr:.3g}", f"{p.log10_lr:.3f}",
                     f"{p.objective:.4f}", f"{m.get('phase_accuracy', math.nan):.3f}",
                     f"{m.get('mode_accuracy', math.nan):.3f}",
                     "nan" if rmse is None or not math.isfinite(rmse) else f"{rmse:.2f}", f"{p.seconds:.1f}"])
    return rows


def caption(result: TuneResult) -> str:
    return (f"best ({result.method}): lr {result.best.lr:.3g} (probe {result.best.index + 1}), objective"
            f" {result.best.objective:.4f}; default lr {result.default_lr:g}. Objective: {result.objective}."
            f" {result.evaluated} probes evaluated, {result.replayed} replayed from the log.")


def probe_table(result: TuneResult):
    """Every probe, the best marked (*), as a rich Table."""
    from rich.table import Table

    table = Table(title=f"tune-lr {result.method}: {len(result.probes)} probes", caption=caption(result))
    for column in COLUMNS:
        table.add_column(column, justify="left" if column == "kind" else "right")
    for row, p in zip(probe_rows(result), result.probes):
        table.add_row(*row, style="bold green" if p is result.best else None)
    return table


def markdown_table(result: TuneResult) -> str:
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "|".join("---" for _ in COLUMNS) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in probe_rows(result)]
    return "\n".join(lines) + "\n\n" + caption(result)
