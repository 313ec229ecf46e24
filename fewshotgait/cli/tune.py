"""`fewshotgait tune-lr`: a method's fine-tuning learning rate, selected on inner validation subjects."""
from __future__ import annotations

import click

from fewshotgait.cli.common import (
    budget_option,
    data_dir_option,
    device_option,
    executor_options,
    force_option,
    options,
    out_dir_option,
    precision_option,
    print_config_option,
    print_resolved,
    seed_option,
    set_option,
    stdout,
    suite_option,
    tuned_dir_option,
    with_budget,
)


@click.command("tune-lr")
@options(
    click.option("--method", required=True, help="A fine-tuning method (see `fewshotgait methods`), or 'all': every"
                 " fine-tuning method of run.methods."),
    suite_option("quick"),
    budget_option("Probes in all (tune.budget, default 12): tune.initial_points random, then guided."),
    set_option("Override a suite key, e.g. --set tune.validation_subjects=2. Repeatable."),
    data_dir_option("Tune on a recordings directory instead of the suite's data."),
    seed_option,
    out_dir_option("Tuning folder (default results/tune-<suite>-<method>-<UTC time>); re-running on it resumes."),
    force_option("Discard a probe log in --out made with another configuration."),
    tuned_dir_option("Where to register the result for `run` (default $FEWSHOTGAIT_TUNED_DIR or results/tuned)."),
    precision_option,
    device_option,
    executor_options("Where each outer fold's searches run (tune.selection = 'nested'): in this process, a local"
                     " process pool, or Ray.", "Ray cluster address for --executor ray."),
    print_config_option)
def tune_lr(method, suite, budget, overrides, data_dir, seed, out_dir, force, tuned_dir, precision,
            device, executor, workers, address, threads, print_config) -> None:
    """Select a method's fine-tuning learning rate by Bayesian optimisation on inner validation subjects."""
    from pathlib import Path

    from fewshotgait.config import resolve_run
    from fewshotgait.harness.registry import discover
    from fewshotgait.results.run_folder import default_out
    from fewshotgait.harness.tuned_lrs import pinned_methods
    from fewshotgait.tuning.job import tune
    from fewshotgait.tuning.tables import probe_table

    registry = discover()
    config = resolve_run(suite, with_budget(overrides, precision, budget, device, threads), data_dir, seed, registry)
    if print_config:
        from fewshotgait.tuning.job import methods_to_tune
        from fewshotgait.workflows.preview import tune_lr_header

        header = tune_lr_header(config, registry, methods_to_tune(config, registry, method))
        print_resolved(config, registry, "tune-lr", suite, overrides, tuned_dir, header)
        return
    out = Path(out_dir) if out_dir else default_out(f"tune-{config.suite.name}-{method}")
    from fewshotgait.harness.executors import make_executor

    for result in tune(config, registry, method, out, tuned=tuned_dir, force=force,
                       pinned=pinned_methods(overrides), executor=make_executor(executor, workers, address, config.run.device)):
        stdout.print(probe_table(result))
        where = f" fold {result.outer}" if result.outer else ""
        stdout.print(f"{result.method}{where}: best lr {result.best.lr:.4g}; wrote {result.files['json']},"
                     f" {result.files['figure']}; registered {result.files['registered']}")
    stdout.print(f"tuning in {out}")
