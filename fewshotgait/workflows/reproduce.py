"""`fewshotgait reproduce`: the paper's pipeline as one resumable command.

1. Tune: every fine-tuning method's lr of run.methods by Bayesian optimisation on inner folds, as
   the paper did (fewshotgait.tuning.job.tune, method "all"), in OUT/tune, registered in OUT/tuned.
   With tune.parameter = "inner_lr", MAML/FOMAML's alpha is tuned instead, in OUT/tune-inner_lr.
   A method whose lr a --set pins is not tuned (run would ignore the tuned value).
2. Run: the suite with those lrs (fewshotgait.workflows.run.run_suite, tuned_dir OUT/tuned), in OUT/run,
   with its tables and figures.
3. Compare: the run against the paper's tables and claims (fewshotgait.report.compare), written to
   OUT/compare.md and OUT/compare.json.

Each stage has a fixed sub-folder of OUT and resumes there as `tune-lr` and `run` do, so an
interrupted reproduce continues where it stopped, and a finished one re-prints its comparison
without computing anything. The same configuration (suite, --set overrides) feeds both stages.
Only the CLI imports this module.
"""
from __future__ import annotations

import copy
import os
from dataclasses import dataclass, field
from pathlib import Path

from fewshotgait.harness.run_folder import RunFolder
from fewshotgait.harness.tuned_lrs import pinned_methods
from fewshotgait.report.bundle import rebuild, write_outputs
from fewshotgait.report.compare import ComparedRun, Comparison, against_paper
from fewshotgait.report.compare_render import to_json, to_markdown
from fewshotgait.report.paper import load as load_paper
from fewshotgait.tuning.job import tune
from fewshotgait.tuning.search import TuneResult
from fewshotgait.util.atomic import atomic_write_text
from fewshotgait.util.progress import Progress
from fewshotgait.workflows.run import run_suite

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


def unpinned_methods(config: dict, registry: dict, pinned) -> tuple[list[str], dict]:
    """The fine-tuning methods of run.methods to tune, and those left out because a --set pins their lr."""
    names, skipped = [], {}
    for name in config["run"]["methods"]:
        method = registry[name].method
        if method is None or not method.fine_tunes:
            continue  # DE, broken plugins: no lr (tune-lr all leaves them out too)
        if name in pinned:
            skipped[name] = "its lr is set with --set"
        else:
            names.append(name)
    return names, skipped


def tuning_stages(config: dict, registry: dict, names: list[str]) -> list[tuple[str, str, list[str]]]:
    """(sub-folder, tune.parameter, methods) of each tuning call.

    tune.parameter = "lr" (the default): one call tunes every method's fine-tuning lr. "inner_lr": the
    methods with an inner step (MAML, FOMAML) get their alpha tuned in OUT/tune-inner_lr, and the
    others their fine-tuning lr in OUT/tune, as tune-lr would refuse alpha for a method without one.
    """
    if config["tune"]["parameter"] == "lr":
        return [(TUNE, "lr", names)] if names else []

    def has_alpha(name):
        method = registry[name].method
        return "inner_lr" in config.get(method.settings_section or "", {})

    stages = [(TUNE, "lr", [n for n in names if not has_alpha(n)]),
              (f"{TUNE}-inner_lr", "inner_lr", [n for n in names if has_alpha(n)])]
    return [stage for stage in stages if stage[2]]


def reproduce(config: dict, registry: dict, out: str | os.PathLike, overrides=(), force: bool = False,
              progress: Progress | None = None, executor=None) -> Reproduction:
    """Tune, run and compare; every stage resumes in its sub-folder of `out`."""
    out = Path(out)
    progress = progress or Progress()
    pinned = pinned_methods(overrides)
    names, not_tuned = unpinned_methods(config, registry, pinned)
    results = []
    for folder, parameter, group in tuning_stages(config, registry, names):
        # run.methods is no input of a probe's value (tuning.probe_key): narrowing it only picks
        # which methods are tuned.
        tuning_config = copy.deepcopy(config)
        tuning_config["run"]["methods"] = group
        tuning_config["tune"]["parameter"] = parameter
        progress.log(f"reproduce: tuning {parameter} of {', '.join(group)} in {out / folder}")
        results += [(parameter, result) for result in tune(tuning_config, registry, "all", out / folder,
                                                             tuned=out / TUNED, force=force, progress=progress)]
    progress.log(f"reproduce: running suite {config['suite']['name']} in {out / RUN}")
    folder, failures = run_suite(config, registry, out / RUN, force=force, progress=progress, pinned_lr=pinned,
                                 tuned_dir=out / TUNED, executor=executor)
    bundle = rebuild(folder)
    write_outputs(folder, bundle)
    comparison = against_paper(ComparedRun(folder.path, folder.read_manifest(), bundle), load_paper())
    files = {"markdown": out / "compare.md", "json": out / "compare.json"}
    atomic_write_text(files["markdown"], to_markdown(comparison))
    atomic_write_text(files["json"], to_json(comparison))
    return Reproduction(out, results, not_tuned, folder, failures, comparison, files)


__all__ = ["reproduce", "Reproduction", "tuning_stages", "TUNE", "TUNED", "RUN"]
