"""`fewshotgait run`, `report`, `compare`, `reproduce` and `export`: a suite's run and what is made of it."""
from __future__ import annotations

import sys

import click

from fewshotgait.report.formats import RUN_FORMATS

# compare's formats (report.compare_render.COMPARE_FORMATS, which imports the reports: named here for --help).
COMPARE_FORMAT_NAMES = ["rich", "markdown", "csv", "json"]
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
    report_failures,
    seed_option,
    set_option,
    stdout,
    suite_option,
    tuned_dir_option,
    with_budget,
    with_precision,
)


@click.command()
@options(
    suite_option("quick"),
    set_option("Override a suite key, e.g. --set maml.meta_epochs=50 --set \"grid.steps=[0,1,2]\""
               " (quote brackets). Repeatable."),
    data_dir_option("Run on a recordings directory instead of the suite's data."),
    seed_option,
    out_dir_option("Run folder (default results/<suite>-<UTC time>); re-running on it resumes."),
    force_option("Reuse --out even if it holds a run with another configuration."),
    tuned_dir_option("Where tune-lr registers tuned learning rates (default $FEWSHOTGAIT_TUNED_DIR or results/tuned)."),
    executor_options("Where cells run: in this process, a local process pool, or Ray.",
                     "Ray cluster address for --executor ray ('auto' joins a running one)."),
    precision_option,
    device_option,
    print_config_option)
def run(suite, overrides, data_dir, seed, out_dir, force, tuned_dir, executor, workers, address, threads, precision,
        device, print_config) -> None:
    """Run a suite: pre-train, adapt and score every fold x method x repeat; print the tables."""
    from fewshotgait.api import run_suite
    from fewshotgait.report.console import print_result_tables

    if print_config:
        from fewshotgait.config import resolve_run
        from fewshotgait.harness.registry import discover

        registry = discover()
        sets = with_precision(overrides, precision, device, threads)
        config = resolve_run(suite, sets, data_dir, seed, registry)
        print_resolved(config, registry, "run", suite, sets, tuned_dir)
        return

    result = run_suite(suite, data=data_dir, out=out_dir, overrides=with_precision(overrides, precision, device, threads), seed=seed,
                       force=force, executor=executor, workers=workers, address=address, tuned_dir=tuned_dir)
    print_result_tables(stdout, result.bundle, result.config.run.protocol, suite)
    stdout.print(f"results in {result.path}")
    report_failures(result.failures, f"failed; the others are complete in {result.path}")


@click.command("report")
@click.argument("run_dir", type=click.Path(file_okay=False))
@click.option("--format", "fmt", type=click.Choice(list(RUN_FORMATS)), default="rich", show_default=True,
              help="; ".join(f"{f.name}: {f.description}" for f in RUN_FORMATS.values()) + ".")
@click.option("--out", "out_file", type=click.Path(dir_okay=False), default=None,
              help="With a format that writes a file (html): where to write it (default RUN/report.html).")
@click.option("--no-files", is_flag=True, help="Only print; do not rewrite the run folder's tables and figures.")
def report_command(run_dir: str, fmt: str, out_file: str | None, no_files: bool) -> None:
    """Rebuild every table and figure of a run from its records.jsonl."""
    from fewshotgait.report.bundle import write_outputs
    from fewshotgait.report.run import Run

    if out_file and not RUN_FORMATS[fmt].writes_file:
        raise click.UsageError(f"--out is for --format {' or '.join(n for n, f in RUN_FORMATS.items() if f.writes_file)}")
    run = Run(run_dir)
    if not no_files:
        write_outputs(run.folder, run.bundle)
    text = run.render(fmt, stdout, out_file)
    if text is not None:
        click.echo(text, nl=False)


@click.command("export")
@click.argument("run_dir", type=click.Path(file_okay=False))
@click.option("--method", required=True, help="A method of the run.")
@click.option("--subject", required=True, help="A held-out subject of the run (one of its folds).")
@click.option("--steps", type=int, default=None, help="Fine-tuning steps (default: report.s3_steps).")
@click.option("--out", "out_file", type=click.Path(dir_okay=False), required=True, help="TorchScript file to write.")
@click.option("--data", "data_dir", type=click.Path(file_okay=False), default=None,
              help="The run's recordings directory, when the run was made on data in memory.")
def export_command(run_dir, method, subject, steps, out_file, data_dir) -> None:
    """Adapt one held-out subject's model as the run did and write it as TorchScript (ONNX too when possible)."""
    from fewshotgait.workflows.export import export

    written = export(run_dir, method, subject, out_file, steps=steps, data=data_dir)
    info = written["info"]
    stdout.print(f"wrote {written['torchscript']}: {info['method']} adapted to {info['subject']},"
                 f" {info['steps']} steps on {info['calibration_windows']} calibration windows"
                 f" ({info['calibration_seconds']:g} s of each trial)")
    if written["onnx"]:
        stdout.print(f"wrote {written['onnx']}")
    else:
        print(f"fewshotgait: {written['onnx_note']}", file=sys.stderr)


@click.command("compare")
@click.argument("runs", nargs=-1, required=True, type=click.Path(file_okay=False))
@click.option("--paper", is_flag=True, help="Compare one run with the paper's Tables I and II, and check the"
              " paper's claims.")
@click.option("--format", "fmt", type=click.Choice(COMPARE_FORMAT_NAMES), default="rich", show_default=True,
              help="rich and markdown hold the rows and the claims, csv the rows only, json both and the notes.")
def compare_command(runs: tuple[str, ...], paper: bool, fmt: str) -> None:
    """Compare RUN with the paper (--paper), or RUN_A with RUN_B (paired tests across subjects)."""
    from fewshotgait.errors import ConfigError
    from fewshotgait.report.compare import against_paper, between_runs, load_compared_run
    from fewshotgait.report.compare_render import render_comparison

    if paper and len(runs) != 1:
        raise ConfigError(f"compare --paper takes one run folder, got {len(runs)}")
    if not paper and len(runs) != 2:
        raise ConfigError(f"compare takes two run folders (RUN_A RUN_B), or one with --paper; got {len(runs)}")
    if paper:
        from fewshotgait.report.paper import load

        comparison = against_paper(load_compared_run(runs[0]), load())
    else:
        comparison = between_runs(load_compared_run(runs[0]), load_compared_run(runs[1]))
    text = render_comparison(comparison, fmt, stdout)
    if text is not None:
        click.echo(text, nl=False)


@click.command("reproduce")
@options(
    suite_option("paper"),
    set_option("Override a suite key, for both the tuning and the run. Repeatable."),
    budget_option("tune-lr probes per method (tune.budget, default 12)."),
    data_dir_option("Use a recordings directory instead of the suite's data."),
    seed_option,
    out_dir_option("Folder (default results/reproduce-<suite>-<UTC time>) with tune/, tuned/, run/ and compare.md;"
                   " re-running on it resumes."),
    force_option("Reuse --out even if its stages hold another configuration."),
    executor_options("Where the tuning jobs (one per outer fold, nested selection) and the run stage's cells run.",
                     "Ray cluster address for --executor ray."),
    click.option("--format", "fmt", type=click.Choice([n for n in COMPARE_FORMAT_NAMES if n != "csv"]), default="rich",
                 show_default=True, help="How the comparison with the paper is printed."),
    precision_option,
    device_option,
    print_config_option)
def reproduce_command(suite, overrides, budget, data_dir, seed, out_dir, force, executor, workers, address, threads,
                      fmt, precision, device, print_config) -> None:
    """Tune every method's lr on inner folds, run the suite with them, and compare with the paper."""
    from pathlib import Path

    from fewshotgait.config import resolve_run
    from fewshotgait.harness.executors import make_executor
    from fewshotgait.harness.registry import discover
    from fewshotgait.results.run_folder import default_out
    from fewshotgait.report.compare_render import render_comparison
    from fewshotgait.workflows.reproduce import reproduce

    registry = discover()
    config = resolve_run(suite, with_budget(overrides, precision, budget, device, threads), data_dir, seed, registry)
    out = Path(out_dir) if out_dir else default_out(f"reproduce-{config.suite.name}")
    if print_config:
        from fewshotgait.workflows.preview import reproduce_header
        from fewshotgait.workflows.reproduce import TUNED

        # The run stage reads tuned lrs from OUT/tuned only (a new OUT has none yet).
        print_resolved(config, registry, "reproduce", suite, overrides, out / TUNED,
                       reproduce_header(config, registry, overrides))
        return
    result = reproduce(config, registry, out, overrides=overrides, force=force,
                       executor=make_executor(executor, workers, address, config.run.device))
    for parameter, tuned in result.tuned:
        where = f" fold {tuned.outer}" if tuned.outer else ""
        stdout.print(f"tuned {tuned.method}{where}: {parameter} {tuned.best.lr:.4g} (objective {tuned.best.objective:.4f},"
                     f" {len(tuned.probes)} probes) in {tuned.files['json']}", markup=False, highlight=False)
    if result.values_table:
        click.echo(result.values_table)
    for name, why in result.not_tuned.items():
        stdout.print(f"not tuned {name}: {why}", markup=False, highlight=False)
    text = render_comparison(result.comparison, fmt, stdout)
    if text is not None:
        click.echo(text, nl=False)
    stdout.print(f"run in {result.folder.path}; comparison in {result.files['markdown']} and {result.files['json']}",
                 markup=False, highlight=False)
    report_failures(result.failures, "failed; re-run the same command to retry them")
