"""The command line: it parses, delegates to the library, and prints. No logic lives here.

Every bad input (FewShotGaitError or a click usage error) becomes one line on stderr and exit
status 2, without a traceback; --debug shows the traceback of a FewShotGaitError too.
"""
from __future__ import annotations

import json
import sys
import traceback

import click
from rich.console import Console

from fewshotgait.errors import FewShotGaitError

# Tables are wide: when output goes to a file or pipe, do not wrap them at rich's default 80.
stdout = Console(width=None if sys.stdout.isatty() else 160)


def fail(message: str) -> None:
    # Plain print: rich would wrap long lines and read markup in paths.
    print(f"fewshotgait: error: {message}", file=sys.stderr)


class Group(click.Group):
    """A click group whose errors are one line and exit 2."""

    def main(self, args=None, prog_name=None, **extra):
        debug = "--debug" in (sys.argv[1:] if args is None else args)
        try:
            return super().main(args=args, prog_name=prog_name, standalone_mode=False, **extra)
        except click.exceptions.Exit as exc:
            sys.exit(exc.exit_code)
        except click.Abort:
            fail("interrupted")
            sys.exit(130)
        except click.ClickException as exc:
            fail(exc.format_message().replace("\n", " "))
            sys.exit(2)
        except FewShotGaitError as exc:
            if debug:
                traceback.print_exc()
            fail(str(exc))
            sys.exit(2)
        except OSError as exc:  # a read-only results folder, a full disk: the environment, not a bug
            if debug:
                traceback.print_exc()
            where = f"{exc.filename}: " if exc.filename else ""
            fail(f"{where}{exc.strerror or exc}")
            sys.exit(2)


@click.group(cls=Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--debug", is_flag=True, help="Show tracebacks for input errors too.")
@click.version_option(package_name="fewshotgait")
def main(debug: bool) -> None:
    """Benchmark few-shot adaptation methods for gait-phase and terrain estimation from soft sensors."""


# --------------------------------------------------------------------------------------------- data
@main.group(cls=Group)
def data() -> None:
    """Inspect, validate, simulate and plot recordings."""


data_option = click.option("--data", "data_dir", type=click.Path(file_okay=False), default=None,
                           help="A recordings directory (default: the embedded simulator).")
window_option = click.option("--window", type=click.IntRange(min=1), default=100, show_default=True,
                             help="Window length in frames (a trial must hold at least one window).")


DEFAULT_CHECK_SECONDS = (1.0, 2.0, 3.0, 4.0, 5.0)


@data.command()
@click.argument("directory", type=click.Path())
@click.option("--window", type=click.IntRange(min=1), default=None,
              help="Window length in frames (default: the --suite's data.window, else 100).")
@click.option("--suite", default=None, help="Check the calibration lengths, window and run.min_evaluation_seconds"
              " of this suite (default: 1-5 s, window 100, 1 s of evaluation).")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def validate(directory: str, window: int | None, suite: str | None, as_json: bool) -> None:
    """Check a recordings directory against the data contract and summarise it."""
    from fewshotgait.data.datasets import load_data, summarize
    from fewshotgait.harness.cells import MIN_SUBJECTS_PER_POINT, serving
    from fewshotgait.report.console import print_data_summary, print_serving

    lengths, min_eval = DEFAULT_CHECK_SECONDS, 1.0
    if suite is not None:
        from fewshotgait.harness.config import resolve_run
        from fewshotgait.harness.registry import discover

        config = resolve_run(suite, [], None, None, discover())
        lengths, min_eval = config["grid"]["calibration_seconds"], config["run"]["min_evaluation_seconds"]
        window = window or config["data"]["window"]
    window = window or 100
    dataset = load_data(directory, window=window)
    summary = {**summarize(dataset), "window": window, "min_evaluation_seconds": min_eval,
               "calibration": serving(dataset, window, lengths, min_eval)}
    if as_json:
        click.echo(json.dumps(summary, indent=2))
    else:
        print_data_summary(stdout, summary)
        print_serving(stdout, summary)
        stdout.print(f"[green]OK[/green]: {directory} follows the recordings contract.")
    if summary["subjects"] < MIN_SUBJECTS_PER_POINT:
        print(f"fewshotgait: warning: {directory} holds a single subject; leave-one-subject-out needs at least"
              f" {MIN_SUBJECTS_PER_POINT}", file=sys.stderr)
    for row in summary["calibration"]:
        if summary["subjects"] >= MIN_SUBJECTS_PER_POINT and row["subjects"] < MIN_SUBJECTS_PER_POINT:
            print(f"fewshotgait: warning: {row['calibration_seconds']:g} s of calibration fits {row['subjects']}"
                  f" subject(s); a run refuses a grid point with fewer than {MIN_SUBJECTS_PER_POINT}", file=sys.stderr)


@data.command()
@data_option
@window_option
@click.option("--seed", type=int, default=0, show_default=True, help="Simulator seed.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def summary(data_dir: str | None, window: int, seed: int, as_json: bool) -> None:
    """Subjects x modes: trials, seconds and phase shares."""
    from fewshotgait.data.datasets import load_data, summarize
    from fewshotgait.report.console import print_data_summary

    result = summarize(load_data(data_dir, window=window, seed=seed))
    if as_json:
        click.echo(json.dumps(result, indent=2))
    else:
        print_data_summary(stdout, result)


@data.command()
@click.option("--out", "out_dir", type=click.Path(file_okay=False), required=True, help="Directory to write.")
@click.option("--subjects", type=click.IntRange(min=2), default=9, show_default=True)
@click.option("--treadmill-seconds", type=click.FloatRange(min=2.0), default=120.0, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--format", "fmt", type=click.Choice(["csv", "parquet"]), default="csv", show_default=True)
@click.option("--preset", default="calibrated", show_default=True,
              help="Simulator preset: 'calibrated' (the default) or 'clean' (the simulator before realism).")
def synth(out_dir: str, subjects: int, treadmill_seconds: float, seed: int, fmt: str, preset: str) -> None:
    """Export the simulator's dataset in the recordings contract (CSV or Parquet + dataset.json)."""
    from fewshotgait.data.datasets import load_data
    from fewshotgait.data.recordings import write_recordings
    from fewshotgait.data.simulator import preset_values

    preset_values(preset)  # refuses an unknown preset before anything is written
    dataset = load_data(None, simulator_overrides={"preset": preset, "subjects": subjects,
                                                   "treadmill_seconds": treadmill_seconds}, seed=seed)
    written = write_recordings(dataset, out_dir, fmt=fmt)
    stdout.print(f"wrote {len(written)} files ({dataset.frames} frames, {len(dataset.trials)} trials) to {out_dir}")


@data.command("import")
@click.argument("src", type=click.Path())
@click.option("--map", "map_file", type=click.Path(dir_okay=False), required=True,
              help="TOML map: source columns, label values and where the phase comes from (README).")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), required=True,
              help="Recordings directory to write (must not exist, or be empty).")
@click.option("--format", "fmt", type=click.Choice(["csv", "parquet"]), default="csv", show_default=True)
def data_import(src: str, map_file: str, out_dir: str, fmt: str) -> None:
    """Convert CSV/Parquet recordings (phases from events or contacts) into the recordings contract."""
    from fewshotgait.data.importer import import_recordings

    done = import_recordings(src, map_file, out_dir, fmt=fmt)
    stdout.print(f"wrote {done['trials']} trials of {done['subjects']} subjects ({done['frames']} frames) to"
                 f" {done['out']}; {done['trimmed_frames']} leading frames without a determinable phase trimmed")


@data.command()
@click.option("--out", "out_dir", type=click.Path(file_okay=False), required=True,
              help="Directory for the candidates' run folders and calibration.json (an interrupted fit resumes).")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE",
              help="Change the fit's evaluation scale (appended to calibration.FIT_SCALE), e.g. run.folds=['S01','S02'] for a quick look.")
def calibrate(out_dir: str, overrides: tuple[str, ...]) -> None:
    """Refit the simulator's cross-subject shift on the zero-shot DE baseline (docs/SIMULATOR.md)."""
    from fewshotgait.workflows.simfit import fit

    result = fit(out_dir, extra=list(overrides), log=stdout.print)
    best = result["best"]
    stdout.print(f"best: {best['candidate']} (loss {best['loss']:.1f}); written {out_dir}/calibration.json")


@data.command()
@data_option
@click.option("--subject", required=True)
@click.option("--trial", required=True)
@click.option("--out", "out_png", type=click.Path(dir_okay=False), required=True,
              help="Figure to write; the suffix picks the format (.png, .pdf, .svg).")
@click.option("--seed", type=int, default=0, show_default=True, help="Simulator seed.")
@click.option("--start", type=click.FloatRange(min=0), default=0.0, show_default=True, help="First second shown.")
@click.option("--end", type=click.FloatRange(min=0), default=8.0, show_default=True,
              help="Last second shown (0: to the trial's end).")
def show(data_dir: str | None, subject: str, trial: str, out_png: str, seed: int, start: float, end: float) -> None:
    """Plot one trial's channels with the gait phases shaded."""
    from fewshotgait.data.datasets import load_data
    from fewshotgait.errors import ConfigError
    from fewshotgait.report.plots import plot_trial

    if end != 0 and end <= start:
        raise ConfigError(f"--start {start:g} --end {end:g}: an empty time range (--end must be after --start,"
                          " or 0 for the whole trial)")
    seconds = None if start == end == 0 else (start, end or float("inf"))
    plot_trial(load_data(data_dir, seed=seed), subject, trial, out_png, seconds=seconds)
    stdout.print(f"wrote {out_png}")


# ------------------------------------------------------------------------------------ run, report
def precision_option(command):
    # Choices spelled out (not imported) so `--help` does not load torch; config validates too.
    return click.option("--precision", type=click.Choice(["fp32", "bf16"]), default=None,
                        help="Shorthand for --set run.precision=...: bf16 runs matrix products under CPU"
                             " autocast (faster with AMX/AVX512-BF16; README Performance).")(command)


def with_precision(overrides, precision) -> list[str]:
    return list(overrides) + ([f"run.precision={precision}"] if precision else [])


@main.command()
@click.option("--suite", default="quick", show_default=True, help="A suite name (see `fewshotgait suites`) or a .toml path.")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE",
              help="Override a suite key, e.g. --set maml.meta_epochs=50 --set \"grid.steps=[0,1,2]\""
                   " (quote brackets). Repeatable.")
@click.option("--data", "data_dir", type=click.Path(file_okay=False), default=None,
              help="Run on a recordings directory instead of the suite's data.")
@click.option("--seed", type=int, default=None, help="The suite seed (run.seed).")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default=None,
              help="Run folder (default results/<suite>-<UTC time>); re-running on it resumes.")
@click.option("--force", is_flag=True, help="Reuse --out even if it holds a run with another configuration.")
@click.option("--tuned-dir", default=None, type=click.Path(file_okay=False),
              help="Where tune-lr registers tuned learning rates (default $FEWSHOTGAIT_TUNED_DIR or results/tuned).")
@click.option("--executor", type=click.Choice(["local", "processes", "ray"]), default="local", show_default=True,
              help="Where cells run: in this process, a local process pool, or Ray.")
@click.option("--workers", type=click.IntRange(min=1), default=None,
              help="Workers for --executor processes/ray (default: the CPU count).")
@click.option("--address", default=None, help="Ray cluster address for --executor ray ('auto' joins a running one).")
@precision_option
def run(suite, overrides, data_dir, seed, out_dir, force, tuned_dir, executor, workers, address, precision) -> None:
    """Run a suite: pre-train, adapt and score every fold x method x repeat; print the tables."""
    from fewshotgait.api import run_suite
    from fewshotgait.report.console import print_result_tables

    result = run_suite(suite, data=data_dir, out=out_dir, overrides=with_precision(overrides, precision), seed=seed,
                       force=force, executor=executor, workers=workers, address=address, tuned_dir=tuned_dir)
    out, failures = result.path, result.failures
    print_result_tables(stdout, result.built(), result.config["run"]["protocol"])
    stdout.print(f"results in {out}")
    if failures:
        for failure in failures:
            print(f"fewshotgait: failed: cell {failure['cell']}: {failure['error']}", file=sys.stderr)
        print(f"fewshotgait: {len(failures)} cell(s) failed; the others are complete in {out}", file=sys.stderr)
        sys.exit(1)


@main.command("tune-lr")
@click.option("--method", required=True, help="A fine-tuning method (see `fewshotgait methods`), or 'all': every"
              " fine-tuning method of run.methods.")
@click.option("--suite", default="quick", show_default=True, help="A suite name (see `fewshotgait suites`) or a .toml path.")
@click.option("--budget", type=click.IntRange(min=1), default=None,
              help="Probes in all (tune.budget, default 12): tune.initial_points random, then guided.")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE",
              help="Override a suite key, e.g. --set tune.validation_subjects=2. Repeatable.")
@click.option("--data", "data_dir", type=click.Path(file_okay=False), default=None,
              help="Tune on a recordings directory instead of the suite's data.")
@click.option("--seed", type=int, default=None, help="The suite seed (run.seed).")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default=None,
              help="Tuning folder (default results/tune-<suite>-<method>-<UTC time>); re-running on it resumes.")
@click.option("--force", is_flag=True, help="Discard a probe log in --out made with another configuration.")
@click.option("--tuned-dir", default=None, type=click.Path(file_okay=False),
              help="Where to register the result for `run` (default $FEWSHOTGAIT_TUNED_DIR or results/tuned).")
@precision_option
def tune_lr(method, suite, budget, overrides, data_dir, seed, out_dir, force, tuned_dir, precision) -> None:
    """Select a method's fine-tuning learning rate by Bayesian optimisation on inner validation subjects."""
    from pathlib import Path

    from fewshotgait.harness.config import resolve_run
    from fewshotgait.harness.registry import discover
    from fewshotgait.harness.run_folder import default_out
    from fewshotgait.tuning.job import tune
    from fewshotgait.tuning.tables import probe_table

    registry = discover()
    extra = with_precision(overrides, precision) + ([f"tune.budget={budget}"] if budget is not None else [])
    config = resolve_run(suite, extra, data_dir, seed, registry)
    out = Path(out_dir) if out_dir else default_out(f"tune-{config['suite']['name']}-{method}")
    for result in tune(config, registry, method, out, tuned=tuned_dir, force=force):
        stdout.print(probe_table(result))
        stdout.print(f"{result.method}: best lr {result.best.lr:.4g}; wrote {result.files['json']},"
                     f" {result.files['figure']}; registered {result.files['registered']}")
    stdout.print(f"tuning in {out}")


@main.command("report")
@click.argument("run_dir", type=click.Path(file_okay=False))
@click.option("--format", "fmt", type=click.Choice(["rich", "markdown", "latex", "csv", "json", "html"]), default="rich",
              show_default=True, help="html: one self-contained file (tables and figures embedded), RUN/report.html.")
@click.option("--out", "out_file", type=click.Path(dir_okay=False), default=None,
              help="With --format html: where to write the page (default RUN/report.html).")
@click.option("--no-files", is_flag=True, help="Only print; do not rewrite the run folder's tables and figures.")
def report_command(run_dir: str, fmt: str, out_file: str | None, no_files: bool) -> None:
    """Rebuild every table and figure of a run from its records.jsonl."""
    from fewshotgait.harness.run_folder import RunFolder
    from fewshotgait.report.bundle import as_json, report, write_outputs
    from fewshotgait.report.console import export_table, print_result_tables

    if out_file and fmt != "html":
        raise click.UsageError("--out is for --format html")
    folder = RunFolder(run_dir)
    built = report(folder)
    if not no_files:
        write_outputs(folder, built)
    if fmt == "rich":
        print_result_tables(stdout, built, folder.read_manifest()["config"]["run"]["protocol"])
    elif fmt == "json":
        click.echo(json.dumps(as_json(built), indent=2))
    elif fmt == "html":
        from fewshotgait.report.html import write

        click.echo(f"wrote {write(folder, built, out_file)}")
    else:
        for table in built["tables"].values():
            click.echo(export_table(table, fmt))
        if fmt == "markdown" and built.get("deployment"):
            from fewshotgait.harness.deployment import markdown

            click.echo(markdown(built["deployment"]))


@main.command("export")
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


@main.command("compare")
@click.argument("runs", nargs=-1, required=True, type=click.Path(file_okay=False))
@click.option("--paper", is_flag=True, help="Compare one run with the paper's Tables I and II, and check the"
              " paper's claims.")
@click.option("--format", "fmt", type=click.Choice(["rich", "markdown", "csv", "json"]), default="rich",
              show_default=True, help="csv holds the comparison rows; the claims are in the other formats.")
def compare_command(runs: tuple[str, ...], paper: bool, fmt: str) -> None:
    """Compare RUN with the paper (--paper), or RUN_A with RUN_B (paired tests across subjects)."""
    from fewshotgait.errors import ConfigError
    from fewshotgait.report.compare import against_paper, between_runs, load_run, render

    if paper and len(runs) != 1:
        raise ConfigError(f"compare --paper takes one run folder, got {len(runs)}")
    if not paper and len(runs) != 2:
        raise ConfigError(f"compare takes two run folders (RUN_A RUN_B), or one with --paper; got {len(runs)}")
    if paper:
        from fewshotgait.report.paper import load

        comparison = against_paper(load_run(runs[0]), load())
    else:
        comparison = between_runs(load_run(runs[0]), load_run(runs[1]))
    text = render(comparison, fmt, stdout)
    if text is not None:
        click.echo(text, nl=False)


@main.command("reproduce")
@click.option("--suite", default="paper", show_default=True, help="A suite name (see `fewshotgait suites`) or a .toml path.")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE",
              help="Override a suite key, for both the tuning and the run. Repeatable.")
@click.option("--budget", type=click.IntRange(min=1), default=None,
              help="tune-lr probes per method (tune.budget, default 12).")
@click.option("--data", "data_dir", type=click.Path(file_okay=False), default=None,
              help="Use a recordings directory instead of the suite's data.")
@click.option("--seed", type=int, default=None, help="The suite seed (run.seed).")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default=None,
              help="Folder (default results/reproduce-<suite>-<UTC time>) with tune/, tuned/, run/ and compare.md;"
                   " re-running on it resumes.")
@click.option("--force", is_flag=True, help="Reuse --out even if its stages hold another configuration.")
@click.option("--executor", type=click.Choice(["local", "processes", "ray"]), default="local", show_default=True,
              help="Where the run stage's cells run (tuning runs in this process).")
@click.option("--workers", type=click.IntRange(min=1), default=None,
              help="Workers for --executor processes/ray (default: the CPU count).")
@click.option("--address", default=None, help="Ray cluster address for --executor ray.")
@click.option("--format", "fmt", type=click.Choice(["rich", "markdown", "json"]), default="rich", show_default=True,
              help="How the comparison with the paper is printed.")
@precision_option
def reproduce_command(suite, overrides, budget, data_dir, seed, out_dir, force, executor, workers, address, fmt,
                      precision) -> None:
    """Tune every method's lr on inner folds, run the suite with them, and compare with the paper."""
    from pathlib import Path

    from fewshotgait.harness.config import resolve_run
    from fewshotgait.harness.executors import make_executor
    from fewshotgait.harness.registry import discover
    from fewshotgait.harness.run_folder import default_out
    from fewshotgait.report.compare import render
    from fewshotgait.workflows.reproduce import reproduce

    registry = discover()
    extra = with_precision(overrides, precision) + ([f"tune.budget={budget}"] if budget is not None else [])
    config = resolve_run(suite, extra, data_dir, seed, registry)
    out = Path(out_dir) if out_dir else default_out(f"reproduce-{config['suite']['name']}")
    result = reproduce(config, registry, out, overrides=overrides, force=force,
                       executor=make_executor(executor, workers, address))
    for parameter, tuned in result.tuned:
        stdout.print(f"tuned {tuned.method}: {parameter} {tuned.best.lr:.4g} (objective {tuned.best.objective:.4f},"
                     f" {len(tuned.probes)} probes) in {tuned.files['json']}", markup=False, highlight=False)
    for name, why in result.not_tuned.items():
        stdout.print(f"not tuned {name}: {why}", markup=False, highlight=False)
    text = render(result.comparison, fmt, stdout)
    if text is not None:
        click.echo(text, nl=False)
    stdout.print(f"run in {result.folder.path}; comparison in {result.files['markdown']} and {result.files['json']}",
                 markup=False, highlight=False)
    if result.failures:
        for failure in result.failures:
            print(f"fewshotgait: failed: cell {failure['cell']}: {failure['error']}", file=sys.stderr)
        print(f"fewshotgait: {len(result.failures)} cell(s) failed; re-run the same command to retry them",
              file=sys.stderr)
        sys.exit(1)


@main.command("suites")
def list_suites_command() -> None:
    """List the declared suites."""
    from rich.table import Table

    from fewshotgait.harness.config import list_suites
    from fewshotgait.util.toml import tomllib

    table = Table(title="Suites")
    table.add_column("name")
    table.add_column("description")
    for name, path in list_suites().items():
        try:
            description = tomllib.loads(path.read_text()).get("suite", {}).get("description", "")
        except tomllib.TOMLDecodeError as exc:
            description = f"[red]broken[/red]: {exc}"
        table.add_row(name, description)
    stdout.print(table)


# ------------------------------------------------------------------------------------------ methods
@main.command("methods")
@click.option("--json", "as_json", is_flag=True, help="Print the list as JSON.")
def list_methods(as_json: bool) -> None:
    """List every discovered method (built-in and plugins); broken plugins are warnings."""
    from fewshotgait.harness.registry import discover
    from fewshotgait.report.console import print_methods

    entries = discover()
    if as_json:
        click.echo(json.dumps([{"name": e.name, "package": e.package, "version": e.version,
                                "description": e.description, "target": e.target, "error": e.error}
                               for e in entries.values()], indent=2))
        return
    print_methods(stdout, entries)
    for entry in entries.values():
        if entry.error:
            print(f"fewshotgait: warning: method {entry.name!r} from {entry.package} {entry.version} is broken:"
                  f" {entry.error}", file=sys.stderr)



# -------------------------------------------------------------------------------------------- bench
@main.command("bench")
@click.option("--smoke", is_flag=True, help="Tiny sizes, no suites: shows that it works (figures not meaningful).")
@click.option("--json", "json_path", type=click.Path(dir_okay=False), default=None, help="Also write the figures here.")
@click.option("--threads", type=click.IntRange(min=1), default=None, help="torch threads (default: torch's).")
@click.option("--no-suites", is_flag=True, help="Skip the quick-suite run and the eval_stride comparison.")
@click.option("--no-probe", is_flag=True, help="Skip the paper-scale peak-RSS probe run.")
def bench_command(smoke, json_path, threads, no_suites, no_probe) -> None:
    """Measure the engine against the reference loops; estimate the paper suite's cost."""
    from fewshotgait.bench.runner import command

    command(stdout, smoke=smoke, json_path=json_path, threads=threads, suites=False if no_suites else None,
            probe=False if no_probe else None)

if __name__ == "__main__":  # pragma: no cover
    main()
