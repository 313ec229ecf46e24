"""`fewshotgait tune-lr`: the resumable tuning job. It picks the methods, runs the search
(fewshotgait.tuning.search) on the inner-fold objective (fewshotgait.tuning.objective), logs every
probe, writes the tables and the figure (fewshotgait.tuning.tables) and registers the tuned lr.
The procedure for users: `docs/TUNING.md`; the protocol it follows: `docs/PROTOCOL.md` (learning
rates are tuned on validation subjects taken from the training subjects of the fold, never on the
held-out subject).

- Output folder (default results/tune-<suite>-<method>-<UTC time>:
  fewshotgait.results.run_folder.default_out): manifest.json, probes-<m>.jsonl (one JSON line per
  probe; the file is replaced atomically after each probe), probes-<m>.md, tuned-<m>.json,
  tune-<m>.png, artifacts/. Re-running on the same folder resumes: the logged probes are replayed
  into the optimiser and the budget continues.
- Registration: tuned-<m>.json is also written to <tuned dir>/<suite>-<m>.json, where `run` finds
  it (fewshotgait.harness.tuned_lrs: the tuned dir, when a registered value applies, and the precedence).
- tune.selection = "nested" (the default): one search per outer fold, on that fold's inner folds only,
  its probes in probes-<m>-<fold>.jsonl; the file holds each fold's value with its provenance (the
  subjects whose data chose it). "pooled": one search whose objective averages every outer fold's
  inner folds, one value for every fold (probes-<m>.jsonl), as before nested selection.
"""
from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Collection
from pathlib import Path

from fewshotgait.data.datasets import dataset_for
from fewshotgait.engine import device
from fewshotgait.errors import ConfigError, FewShotGaitError
from fewshotgait.config.identity import identity
from fewshotgait.config.sections import TUNED_PARAMETERS
from fewshotgait.config.tree import Config
from fewshotgait.config.upgrade import SCHEMA_VERSION, manifest_config, schema_of
from fewshotgait.harness.cells import Harness
from fewshotgait.harness.seeds import derive_seed
from fewshotgait.results.run_folder import RunFolder, provenance, utc_now
from fewshotgait.harness.tuned_lrs import NESTED, per_fold_values, resolve_lrs, tuned_path
from fewshotgait.tuning import objective
from fewshotgait.tuning.objective import InnerFold, check_points, inner_folds, objective_text, tuning_config
from fewshotgait.tuning.search import ACQUISITION, Probe, TuneResult, best_probe, finite, search
from fewshotgait.tuning.tables import markdown_table, tuning_figure
from fewshotgait.util.atomic import atomic_write_text
from fewshotgait.util.progress import Progress


def methods_to_tune(config: Config, registry: dict, method: str) -> list[str]:
    from fewshotgait.harness.registry import get_method

    parameter = config.tune.parameter
    if method == "all":  # broken plugins and methods without fine-tuning are left out
        names = [n for n in config.run.methods
                 if registry[n].method is not None and registry[n].method.fine_tunes]
        if parameter != "lr":  # only the methods that have an alpha (beta)
            names = [n for n in names if parameter in config.setting_names(n)]
        if not names:
            raise ConfigError(f"no method of run.methods ({', '.join(config.run.methods)}) fine-tunes;"
                              " nothing to tune")
        return names
    entry = registry.get(method)
    if parameter != "lr" and entry is not None and entry.method is not None and \
            parameter not in config.setting_names(method):
        raise ConfigError(f"tune.parameter = {parameter!r}: method {method!r} has no {parameter} to tune"
                          " (only MAML-style methods do)")
    if not get_method(method, registry).fine_tunes:
        tunable = ", ".join(n for n, e in registry.items() if e.method is not None and e.method.fine_tunes)
        raise ConfigError(f"method {method!r} does not fine-tune, so it has no learning rate to tune"
                          f" (tunable: {tunable})")
    return [method]


def tuned_range(method, parameter: str) -> tuple[float, float]:
    """The range tune-lr searches for `parameter`: Method.tunable_ranges where it names it, else tunable."""
    return tuple(getattr(method, "tunable_ranges", {}).get(parameter, method.tunable))


def probe_key(config: Config, fingerprint: str, name: str, entry) -> str:
    """What a probe's value depends on (config.identity "probe": everything but the budget, so a larger
    budget resumes), for the tuned method whether run.methods lists it or not, and the method itself."""
    tuned = config.replace(run=config.run.replace(methods=(name,)))
    return identity(tuned, "probe", data=fingerprint, method=name, version=entry.version, package=entry.package,
                    tunable=list(entry.method.tunable))


def upgraded_probe_key(previous: dict | None, harness: Harness, registry: dict, name: str, entry, key: str) -> str | None:
    """The key a tuning folder written under an older schema gave its probes of `name`, where its
    manifest, upgraded (config.upgrade), describes this same configuration; None otherwise. The probe
    log holds that key on every line, and the older scheme cannot be recomputed from the new one."""
    if not previous or schema_of(previous) == SCHEMA_VERSION or previous.get("kind") != "tune-lr":
        return None
    old = manifest_config(previous, registry)
    fingerprint = (previous.get("data") or {}).get("fingerprint")
    if probe_key(old, fingerprint, name, entry) != key:
        return None
    log = harness.folder.path / f"probes-{name}.jsonl"
    first = log.read_text(encoding="utf-8").splitlines()[:1] if log.is_file() else []
    try:
        return json.loads(first[0]).get("key") if first else None
    except json.JSONDecodeError:
        return None


def read_probes(path: Path, key: str, force: bool, upgraded_from: str | None = None) -> list[Probe]:
    """The probes logged under `key`; those under `upgraded_from` too (the key an older schema gave the
    same configuration: upgraded_probe_key), which are rewritten under `key`."""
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
        if record.get("key") != key and not (upgraded_from is not None and record.get("key") == upgraded_from):
            if force:
                return []
            raise FewShotGaitError(f"{path}: probes of another configuration (key {record.get('key')} != {key});"
                                   " use another --out or --force")
        probes.append(Probe.from_json(record))
    if upgraded_from is not None and any(json.loads(line).get("key") == upgraded_from for line in lines[:len(probes)]):
        write_probes(path, probes, key)  # under this schema's key from now on
    return probes


def write_probes(path: Path, probes: list[Probe], key: str) -> None:
    atomic_write_text(path, "".join(json.dumps({**p.to_json(), "key": key}, sort_keys=True) + "\n" for p in probes))


def tune(config: dict, registry: dict, method: str, out: str | os.PathLike, tuned: str | os.PathLike | None = None,
         force: bool = False, progress: Progress | None = None, pinned: Collection[str] = (),
         executor=None, dataset=None) -> list[TuneResult]:
    """Tune `method` ('all': every fine-tuning method of run.methods); write and register the results.

    The registered values of the parameters tuned before this one (TUNED_PARAMETERS order: alpha, beta,
    then the fine-tuning lr) are used, unless tune.use_tuned is false or a --set pins them (`pinned`,
    tuned_lrs.pinned_methods): beta is tuned at the tuned alpha, the lr at both.

    `executor` (fewshotgait.harness.executors, nested selection only): each outer fold's searches are
    one job on a worker, the outer folds in parallel; what they log and register is what this process
    would (a search depends only on its seed and its inner folds). `dataset` (in memory, as
    workflows.run.run_config takes it) replaces the configuration's own data."""
    names = methods_to_tune(config, registry, method)  # refuses DE before any data is loaded
    progress = progress or Progress()
    skipped = [n for n in config.run.methods if n not in names] if method == "all" else []
    if skipped:
        progress.log(f"tune-lr all: {', '.join(names)} (not {', '.join(skipped)}: no fine-tuning lr, or broken)")
    out = Path(out)
    dataset = dataset if dataset is not None else dataset_for(config)
    harness = Harness(tuning_config(config), registry, dataset, RunFolder(out), progress)
    earlier = TUNED_PARAMETERS[:TUNED_PARAMETERS.index(config.tune.parameter)]
    harness.config, block, note = resolve_lrs(harness.config, registry, harness.fingerprint, pinned, tuned,
                                              parameters=earlier, methods=names,
                                              folds=[f.held_out for f in harness.folds])
    harness.use_values(block)  # each outer fold's inner folds are scored at that fold's earlier values
    if note:
        progress.log(note)
    folds = inner_folds(harness)
    check_points(harness, folds)
    # run.threads for the whole search, as in run_config (compute_scope sets it too; this keeps the
    # count from toggling between scopes and covers the host-side scoring between them).
    with harness.folder.lock("tune-lr"), progress, device.threads(harness.config.run.threads):
        progress.log(f"device: {device.describe(harness.device)} (run.device)")  # after the input checks
        try:
            (out / "artifacts").mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise FewShotGaitError(f"{out}: cannot write the tuning folder ({exc.strerror})") from None
        previous = harness.folder.read_manifest()  # before it is replaced: an older schema's probes resume
        harness.folder.write_manifest(manifest(harness, names, folds))
        if harness.config.tune.selection == NESTED and executor is not None:
            return tune_on_executor(harness, registry, names, folds, out, tuned, force, progress, executor)
        if harness.config.tune.selection == NESTED:
            return [result for name in names
                    for result in tune_nested(harness, registry, name, folds, out, tuned, force, progress)]
        return [tune_method(harness, registry, name, folds, out, tuned, force, progress, previous) for name in names]


def manifest(harness: Harness, names: list[str], folds: list[InnerFold]) -> dict:
    return {"kind": "tune-lr", **provenance(),
            "suite": harness.config.suite.name, "config": harness.config.to_dict(),
            "device": device.describe(harness.device),
            "methods": {n: {"package": harness.registry[n].package, "version": harness.registry[n].version}
                        for n in names},
            "data": {"name": harness.dataset.name, "fingerprint": harness.fingerprint},
            "inner_folds": [{"outer": f.outer, "validation": f.fold.held_out, "train": list(f.fold.train_subjects)}
                            for f in folds]}


def tune_nested(harness: Harness, registry: dict, name: str, folds: list[InnerFold], out: Path, tuned,
                force: bool, progress: Progress, results: list[TuneResult] | None = None) -> list[TuneResult]:
    """One search per outer fold on its own inner folds (or their `results`, computed on workers); one
    file holding every fold's value."""
    outers = list(dict.fromkeys(f.outer for f in folds))
    if results is None:
        results = []
        for outer in outers:
            group = [f for f in folds if f.outer == outer]
            results.append(tune_method(harness, registry, name, group, out, tuned, force, progress, outer=outer))
    document = nested_document(harness, registry[name], name, results, folds, out)
    files = write_nested(harness, name, results, document, out, tuned)
    for result in results:
        result.files = {**result.files, **files}
    return results


def outer_searches(job, outers: list[str], names: list[str], out: str, tuned, force: bool):
    """On a worker: every search of the outer folds `outers` (paired folds share their inner
    pre-training, so they go together), each method of `names` in order, so that DE, TL and SFT share
    theirs too; its probe logs, tables and artifacts are written in `out` (the driver holds the
    folder's lock). Bad input comes back as the error, not retried."""
    from fewshotgait.harness.executors import worker_harness

    harness = worker_harness(job)
    harness.folder = RunFolder(out)
    try:
        folds = inner_folds(harness)
        return [tune_method(harness, harness.registry, name, [f for f in folds if f.outer == outer], Path(out), tuned,
                            force, Progress(enabled=False), outer=outer) for outer in outers for name in names]
    except FewShotGaitError as exc:
        return exc


def tune_on_executor(harness: Harness, registry: dict, names: list[str], folds: list[InnerFold], out: Path, tuned,
                     force: bool, progress: Progress, executor) -> list[TuneResult]:
    """tune_nested with the searches of each outer fold (of each pair of them) a job on the executor's
    workers."""
    outers = list(dict.fromkeys(f.outer for f in folds))
    units: dict[str, list[str]] = {}  # the shared inner pre-training's name (or the outer fold) -> outer folds
    for item in folds:
        unit = units.setdefault(item.fold.pretrain_as or item.outer, [])
        if item.outer not in unit:
            unit.append(item.outer)
    results: list[TuneResult] = []
    progress.start_cells(len(units), len(units))
    executor.start(harness)
    finished = False
    try:
        for unit, result in executor.map(outer_searches, list(units.values()),
                                         lambda u: (u, names, str(out), None if tuned is None else str(tuned), force)):
            if isinstance(result, FewShotGaitError):
                raise result
            if isinstance(result, Exception):
                raise FewShotGaitError(f"tuning outer folds {', '.join(unit)} failed on a worker: {result}")
            results += result
            progress.cell_done()
            progress.log("; ".join(f"{r.method} fold {r.outer}: best {r.best.lr:.3g} (objective {r.best.objective:.4f},"
                                   f" {r.evaluated} probes evaluated)" for r in result))
        finished = True
    finally:
        executor.stop(abort=not finished)
    return [result for name in names
            for result in tune_nested(harness, registry, name, folds, out, tuned, force, progress,
                                      [r for outer in outers for r in results if r.method == name and r.outer == outer])]


def provenance_of(harness: Harness, group: list[InnerFold], name: str) -> dict:
    """The subjects whose data chose a fold's value: its inner folds' training and validation subjects,
    and those of the earlier tuned values it was tuned at."""
    train = {s for f in group for s in f.fold.train_subjects}
    validation = {f.fold.held_out for f in group}
    earlier = per_fold_values({name: harness.values.get(name, {})}).get(group[0].outer, {})
    for entry in earlier.values():
        train |= set(entry["train"])
        validation |= set(entry["validation"])
    return {"train": sorted(train - validation), "validation": sorted(validation)}


def nested_document(harness: Harness, entry, name: str, results: list[TuneResult], folds: list[InnerFold],
                    out: Path) -> dict:
    """tuned-<m>.json under nested selection: every outer fold's value, its provenance, how it was
    searched and every probe."""
    settings, method = harness.config.tune, entry.method
    fold_items = {}
    for result in results:
        group = [f for f in folds if f.outer == result.outer]
        best = result.best
        fold_items[result.outer] = {
            "value": best.lr, "log10_value": best.log10_lr, "objective": best.objective,
            "metrics": finite(best.metrics), "provenance": provenance_of(harness, group, name),
            "inner_folds": [{"validation": f.fold.held_out, "train": list(f.fold.train_subjects)} for f in group],
            "search_seed": result.seed, "probes": [p.to_json() for p in result.probes]}
    return {
        "schema_version": SCHEMA_VERSION, "kind": "fewshotgait tuned learning rate",
        "selection": NESTED,
        "suite": harness.config.suite.name, "method": name, "method_package": entry.package,
        "method_version": entry.version, "data": {"name": harness.dataset.name, "fingerprint": harness.fingerprint},
        "parameter": settings.parameter, "default_lr": float(method.default_lr),
        "objective_definition": results[0].objective,
        "search": {"range": list(tuned_range(method, settings.parameter)), "budget": settings.budget,
                   "initial_points": settings.initial_points, "acquisition": ACQUISITION, "xi": settings.xi},
        "folds": fold_items, "tune": settings.to_dict(), "key": results[0].key, "folder": str(out),
        "created_utc": utc_now(),
    }


def write_nested(harness: Harness, name: str, results: list[TuneResult], document: dict, out: Path, tuned) -> dict:
    """tuned-<m>.json and its registered copy (each fold's table and figure are tune_method's)."""
    text = json.dumps(document, indent=2) + "\n"
    files = {"json": out / f"tuned-{name}.json",
             "registered": tuned_path(tuned, harness.config.suite.name, name, harness.config.tune.parameter)}
    atomic_write_text(files["json"], text)
    try:
        files["registered"].parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(files["registered"], text)
    except OSError as exc:
        raise FewShotGaitError(f"{files['registered']}: cannot register the tuned values ({exc.strerror})") from None
    return files


def tune_method(harness: Harness, registry: dict, name: str, folds: list[InnerFold], out: Path, tuned,
                force: bool, progress: Progress, previous: dict | None = None, outer: str = "") -> TuneResult:
    """One search over `folds` (nested: the inner folds of outer fold `outer`, its probes logged in
    probes-<m>-<outer>.jsonl and nothing registered here; pooled: every inner fold)."""
    entry = registry[name]
    method = entry.method
    settings = harness.config.tune
    budget = settings.budget
    bounds = tuple(math.log10(b) for b in tuned_range(method, settings.parameter))
    seed = derive_seed(harness.seed, "tune", name, outer) if outer else derive_seed(harness.seed, "tune", name)
    key = probe_key(harness.config, harness.fingerprint, name, entry)
    stem = f"{name}-{outer}" if outer else name
    log = out / f"probes-{stem}.jsonl"
    upgraded = None if outer else upgraded_probe_key(previous, harness, registry, name, entry, key)
    logged = read_probes(log, key, force, upgraded)
    replayed = min(len(logged), budget)
    if logged:
        progress.log(f"resuming {name}{f' fold {outer}' if outer else ''}: {replayed} of {budget} probes replayed from {log}"
                     + (f" ({len(logged) - budget} more logged, beyond the budget)" if len(logged) > budget else ""))
    progress.start_cells(budget - replayed, budget - replayed)
    all_probes = list(logged)

    where = f" fold {outer}" if outer else ""

    def evaluate(x: float):
        progress.cell(f"{name}{where} probe {len(all_probes) + 1}/{budget}: lr {10 ** x:.3g}")
        return objective.score(harness, method, name, folds, 10.0 ** x)  # looked up per call: tests count probes

    def on_probe(probe: Probe) -> None:
        all_probes.append(probe)
        write_probes(log, all_probes, key)
        progress.cell_done()
        progress.log(f"{name}{where} probe {probe.index + 1}/{budget} ({probe.kind}): lr {probe.lr:.3g}"
                     f" objective {probe.objective:.4f} ({probe.seconds:.1f} s)")

    started = time.perf_counter()
    probes = search(evaluate, bounds, budget, settings.initial_points, seed, settings.xi, logged, on_probe)
    best = best_probe(probes)
    result = TuneResult(name, probes, best, replayed, len(probes) - replayed, time.perf_counter() - started,
                        float(method.default_lr), objective_text(harness.config), {}, outer=outer, seed=seed, key=key)
    if outer:
        result.files = write_fold_tables(harness, result, bounds, out, stem)
        return result
    document = tuned_document(harness, entry, name, result, folds, key, seed, out)
    result.files = write_results(harness, result, document, bounds, out, tuned)
    return result


def tuned_document(harness: Harness, entry, name: str, result: TuneResult, folds: list[InnerFold], key: str,
                   seed: int, out: Path) -> dict:
    """tuned-<m>.json: the best lr, what it was tuned on and how, and every probe."""
    settings, best, method = harness.config.tune, result.best, entry.method
    return {
        "schema_version": SCHEMA_VERSION, "kind": "fewshotgait tuned learning rate",
        # One value for every fold: held-out subjects' data help choose it (tune.selection, docs/TUNING.md).
        "selection": "pooled",
        "suite": harness.config.suite.name, "method": name, "method_package": entry.package,
        "method_version": entry.version, "data": {"name": harness.dataset.name, "fingerprint": harness.fingerprint},
        "lr": best.lr, "log10_lr": best.log10_lr, "objective": best.objective, "metrics": finite(best.metrics),
        # What "lr" is: the fine-tuning lr, or (MAML) the inner step size alpha that `run` meta-trains at.
        "parameter": settings.parameter,
        "default_lr": float(method.default_lr), "objective_definition": result.objective,
        "search": {"range": list(tuned_range(method, settings.parameter)), "budget": settings.budget,
                   "initial_points": settings.initial_points, "acquisition": ACQUISITION, "xi": settings.xi,
                   "seed": seed},
        "inner_folds": [{"outer": f.outer, "validation": f.fold.held_out, "train": list(f.fold.train_subjects)}
                        for f in folds],
        "tune": settings.to_dict(), "key": key, "folder": str(out),
        "created_utc": utc_now(),
        "probes": [p.to_json() for p in result.probes],
    }


def write_results(harness: Harness, result: TuneResult, document: dict, bounds: tuple[float, float], out: Path,
                  tuned) -> dict:
    """tuned-<m>.json, probes-<m>.md, the registered copy and tune-<m>.png; their paths."""
    name, suite = result.method, harness.config.suite.name
    text = json.dumps(document, indent=2) + "\n"
    files = {"log": out / f"probes-{name}.jsonl", "json": out / f"tuned-{name}.json",
             "table": out / f"probes-{name}.md", "figure": out / f"tune-{name}.png",
             "registered": tuned_path(tuned, suite, name, harness.config.tune.parameter)}
    atomic_write_text(files["json"], text)
    atomic_write_text(files["table"], markdown_table(result) + "\n")
    try:
        files["registered"].parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(files["registered"], text)
    except OSError as exc:
        raise FewShotGaitError(f"{files['registered']}: cannot register the tuned lr ({exc.strerror})") from None
    tuning_figure(result, files["figure"], bounds, harness.config.tune.xi, suite)
    return files


def write_fold_tables(harness: Harness, result: TuneResult, bounds: tuple[float, float], out: Path, stem: str) -> dict:
    """probes-<m>-<fold>.md and tune-<m>-<fold>.png of one outer fold's search."""
    files = {"log": out / f"probes-{stem}.jsonl", "table": out / f"probes-{stem}.md",
             "figure": out / f"tune-{stem}.png"}
    atomic_write_text(files["table"], markdown_table(result) + "\n")
    tuning_figure(result, files["figure"], bounds, harness.config.tune.xi,
                  f"{harness.config.suite.name} fold {result.outer}")
    return files
