"""`fewshotgait reproduce`: the paper's pipeline as one resumable command.

1. Tune: every fine-tuning method's lr of run.methods by Bayesian optimisation on inner folds, as
   the paper did (fewshotgait.tuning.tune, method "all"), in OUT/tune, registered in OUT/tuned.
   A method whose lr a --set pins is not tuned (run would ignore the tuned value).
2. Run: the suite with those lrs (fewshotgait.run.run_suite, tuned_dir OUT/tuned), in OUT/run,
   with its tables and figures.
3. Compare: the run against the paper's tables and claims (fewshotgait.compare), written to
   OUT/compare.md and OUT/compare.json.

Each stage has a fixed sub-folder of OUT and resumes there as `tune-lr` and `run` do, so an
interrupted reproduce continues where it stopped, and a finished one re-prints its comparison
without computing anything. The same configuration (suite, --set overrides) feeds both stages.
Only the CLI imports this module.
"""
from __future__ import annotations

import copy
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

from .atomic import atomic_write_text
from .compare import Comparison, Run, against_paper, to_json, to_markdown
from .paper import load as load_paper
from .progress import Progress
from .results import RunFolder
from .run import report, run_suite, write_outputs
from .tuning import TuneResult, pinned_methods, tune

TUNE, TUNED, RUN = "tune", "tuned", "run"  # the stages' sub-folders of OUT


@dataclass
class Reproduction:
    out: Path
    tuned: list[TuneResult]
    not_tuned: dict  # method -> why it kept its configured lr
    folder: RunFolder
    failures: list[dict]
    comparison: Comparison
    files: dict = field(default_factory=dict)


def default_out(config: dict) -> Path:
    return Path("results") / f"reproduce-{config['suite']['name']}-{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime())}"


def methods_to_tune(config: dict, registry: dict, pinned) -> tuple[list[str], dict]:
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


def reproduce(config: dict, registry: dict, out: str | os.PathLike, overrides=(), force: bool = False,
              progress: Progress | None = None, executor=None) -> Reproduction:
    """Tune, run and compare; every stage resumes in its sub-folder of `out`."""
    out = Path(out)
    progress = progress or Progress()
    pinned = pinned_methods(overrides)
    names, not_tuned = methods_to_tune(config, registry, pinned)
    results = []
    if names:
        # run.methods is no input of a probe's value (tuning.probe_key): narrowing it only picks
        # which methods are tuned.
        tuning_config = copy.deepcopy(config)
        tuning_config["run"]["methods"] = names
        progress.log(f"reproduce: tuning {', '.join(names)} in {out / TUNE}")
        results = tune(tuning_config, registry, "all", out / TUNE, tuned=out / TUNED, force=force, progress=progress)
    progress.log(f"reproduce: running suite {config['suite']['name']} in {out / RUN}")
    folder, failures = run_suite(config, registry, out / RUN, force=force, progress=progress, pinned_lr=pinned,
                                 tuned_dir=out / TUNED, executor=executor)
    built = report(folder)
    write_outputs(folder, built)
    comparison = against_paper(Run(folder.path, folder.read_manifest(), built), load_paper())
    files = {"markdown": out / "compare.md", "json": out / "compare.json"}
    atomic_write_text(files["markdown"], to_markdown(comparison))
    atomic_write_text(files["json"], to_json(comparison))
    return Reproduction(out, results, not_tuned, folder, failures, comparison, files)


__all__ = ["reproduce", "Reproduction", "default_out", "TUNE", "TUNED", "RUN"]
