"""`fewshotgait reproduce`: the paper's pipeline as one resumable command.

1. Tune, on inner folds by Bayesian optimisation as the paper did (fewshotgait.tuning.job.tune, method
   "all"), the parameters of tune.reproduce in the order alpha, beta, lr (by default all three):
   MAML/FOMAML's alpha (inner_lr) in OUT/tune-inner_lr, then their beta (meta_lr) at the tuned alpha in
   OUT/tune-meta_lr, then every fine-tuning method's lr in OUT/tune (MAML's at the tuned alpha and
   beta), each registered in OUT/tuned. The paper tunes alpha and beta and reports neither, so
   reproduce tunes them by default. A value a --set pins is not tuned (run would ignore it).
2. Run: the suite with those lrs (fewshotgait.workflows.run.run_config, tuned_dir OUT/tuned), in OUT/run,
   with its tables and figures.
3. Compare: the run against the paper's tables and claims (fewshotgait.report.compare), written to
   OUT/compare.md and OUT/compare.json.

Each stage has a fixed sub-folder of OUT and resumes there as `tune-lr` and `run` do, so an
interrupted reproduce continues where it stopped, and a finished one re-prints its comparison
without computing anything. The same configuration (suite, --set overrides) feeds both stages.
Only the CLI imports this module.
"""
from __future__ import annotations

import math
import os
from collections.abc import Collection
from dataclasses import dataclass, field
from pathlib import Path

from fewshotgait.config.tree import Config
from fewshotgait.errors import ConfigError
from fewshotgait.config.sections import TUNED_PARAMETERS
from fewshotgait.results.run_folder import RunFolder
from fewshotgait.harness.tuned_lrs import pinned_methods
from fewshotgait.report.bundle import write_outputs
from fewshotgait.report.compare import Comparison, against_paper
from fewshotgait.report.run import Run
from fewshotgait.report.compare_render import to_json, to_markdown
from fewshotgait.report.paper import load as load_paper
from fewshotgait.tuning.job import tune
from fewshotgait.tuning.search import TuneResult
from fewshotgait.util.atomic import atomic_write_text
from fewshotgait.util.progress import Progress
from fewshotgait.workflows.run import run_config

TUNE, TUNED, RUN = "tune", "tuned", "run"  # the stages' sub-folders of OUT


@dataclass
class Reproduction:
    out: Path
    tuned: list[tuple[str, TuneResult]]  # (tune.parameter, its result) per tuned method
    not_tuned: dict  # method -> why it kept its configured lr
    folder: RunFolder
    failures: list[dict]
    comparison: Comparison
    files: dict = field(default_factory=dict)
    values_table: str = ""  # the values selected per fold and method (values_markdown)


def values_markdown(manifest: dict) -> str:
    """The values the run used, per fold and method (its manifest's "lr" block), with their spread
    across folds: min, max and max/min in decades; a fold without a tuned value shows its source."""
    folds = list(manifest.get("folds") or [])
    rows = []
    for name, item in (manifest.get("lr") or {}).items():
        per_fold = item.get("folds") or {}
        keys = list(dict.fromkeys(k for values in per_fold.values() for k in values)) or [f"{name}.lr"]
        for key in keys:
            cells, numbers = [], []
            for fold in folds:
                entry = (per_fold.get(fold) or {}).get(key)
                if entry is not None:
                    cells.append(f"{entry['value']:.3g}")
                    numbers.append(entry["value"])
                elif key == f"{name}.lr":
                    cells.append(f"{item['value']:.3g} ({item['source']})")
                else:
                    cells.append("-")
            spread = ([f"{min(numbers):.3g}", f"{max(numbers):.3g}",
                       f"{math.log10(max(numbers) / min(numbers)):.2f}" if min(numbers) > 0 else "-"]
                      if numbers else ["-", "-", "-"])
            rows.append([name, key.split(".", 1)[1], *cells, *spread])
    header = ["method", "value", *folds, "min", "max", "spread (decades)"]
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return (f"Values selected per fold ({manifest.get('selection', 'before nested selection')}):\n\n"
            + "\n".join(lines) + "\n")


def unpinned_methods(config: Config, registry: dict, pinned) -> tuple[list[str], dict]:
    """The fine-tuning methods of run.methods to tune, and those left out because a --set pins their lr."""
    names, skipped = [], {}
    for name in config.run.methods:
        method = registry[name].method
        if method is None or not method.fine_tunes:
            continue  # DE, broken plugins: no lr (tune-lr all leaves them out too)
        if name in pinned:
            skipped[name] = "its lr is set with --set"
        else:
            names.append(name)
    return names, skipped


def tuning_stages(config: Config, registry: dict, names: list[str],
                  pinned: Collection[str] = ()) -> list[tuple[str, str, list[str]]]:
    """(sub-folder, tune.parameter, methods) of each tuning call, in the order they run.

    tune.reproduce lists the parameters; they run as TUNED_PARAMETERS orders them (alpha, beta, lr),
    since each is tuned at the values of those before it. Of `names` (fine-tuning methods), "lr" tunes
    those whose lr no --set pins (`pinned`, tuned_lrs.pinned_methods), in OUT/tune; "inner_lr" /
    "meta_lr" those that have the setting and whose setting no --set pins, in OUT/tune-<parameter>.
    """
    stages = []
    for parameter in (p for p in TUNED_PARAMETERS if p in config.tune.reproduce):
        if parameter == "lr":
            group = [n for n in names if n not in pinned]
        else:
            group = [n for n in names if parameter in config.setting_names(n)
                     and f"{registry[n].method.settings_section}.{parameter}" not in pinned]
        if group:
            stages.append((TUNE if parameter == "lr" else f"{TUNE}-{parameter}", parameter, group))
    return stages


def refuse_tune_parameter(config: Config) -> None:
    """reproduce tunes tune.reproduce's parameters; tune.parameter is tune-lr's setting."""
    if config.tune.parameter != "lr":
        raise ConfigError(f"reproduce tunes the parameters of tune.reproduce ({', '.join(config.tune.reproduce)});"
                          f" tune.parameter = {config.tune.parameter!r} is tune-lr's setting")


def reproduce(config: Config, registry: dict, out: str | os.PathLike, overrides=(), force: bool = False,
              progress: Progress | None = None, executor=None, dataset=None) -> Reproduction:
    """Tune, run and compare; every stage resumes in its sub-folder of `out`. `dataset` (in memory, as
    workflows.run.run_config takes it) replaces the configuration's own data in every stage."""
    out = Path(out)
    progress = progress or Progress()
    pinned = pinned_methods(overrides)
    refuse_tune_parameter(config)
    names, not_tuned = unpinned_methods(config, registry, pinned)
    tunable = [n for n in config.run.methods if registry[n].method is not None and registry[n].method.fine_tunes]
    results = []
    for folder, parameter, group in tuning_stages(config, registry, tunable, pinned):
        # run.methods is no input of a probe's value (tuning.probe_key): narrowing it only picks
        # which methods are tuned.
        tuning_config = config.replace(run=config.run.replace(methods=tuple(group)),
                                       tune=config.tune.replace(parameter=parameter))
        progress.log(f"reproduce: tuning {parameter} of {', '.join(group)} in {out / folder}")
        results += [(parameter, result) for result in tune(tuning_config, registry, "all", out / folder,
                                                             tuned=out / TUNED, force=force, progress=progress,
                                                             pinned=pinned, executor=executor, dataset=dataset)]
    progress.log(f"reproduce: running suite {config.suite.name} in {out / RUN}")
    folder, failures = run_config(config, registry, out / RUN, force=force, progress=progress, pinned_lr=pinned,
                                 tuned_dir=out / TUNED, executor=executor, dataset=dataset)
    run = Run(folder.path)
    write_outputs(folder, run.bundle)
    comparison = against_paper(run, load_paper())
    values = values_markdown(run.manifest)
    files = {"markdown": out / "compare.md", "json": out / "compare.json", "values": out / "values.md"}
    atomic_write_text(files["values"], values)
    atomic_write_text(files["markdown"], values + "\n" + to_markdown(comparison))
    atomic_write_text(files["json"], to_json(comparison))
    return Reproduction(out, results, not_tuned, folder, failures, comparison, files, values)


__all__ = ["reproduce", "Reproduction", "tuning_stages", "TUNE", "TUNED", "RUN"]
