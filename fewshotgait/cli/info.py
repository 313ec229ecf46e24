"""`fewshotgait methods`, `suites` and `bench`: what is installed, and what it costs."""
from __future__ import annotations

import json
import sys

import click

from fewshotgait.cli.common import device_option, stdout


@click.command("suites")
def list_suites_command() -> None:
    """List the declared suites."""
    from fewshotgait.config import suite_descriptions
    from fewshotgait.report.console import print_suites

    print_suites(stdout, suite_descriptions())


@click.command("methods")
@click.option("--json", "as_json", is_flag=True, help="Print the list as JSON.")
def list_methods(as_json: bool) -> None:
    """List every discovered method (built-in and plugins); broken plugins are warnings."""
    from fewshotgait.harness.registry import discover
    from fewshotgait.report.console import print_methods

    entries = discover()
    if as_json:
        click.echo(json.dumps([e.to_json() for e in entries.values()], indent=2))
        return
    print_methods(stdout, entries)
    for entry in entries.values():
        if entry.error:
            print(f"fewshotgait: warning: method {entry.name!r} from {entry.package} {entry.version} is broken:"
                  f" {entry.error}", file=sys.stderr)


@click.command("bench")
@click.option("--smoke", is_flag=True, help="Tiny sizes, no suites: shows that it works (figures not meaningful).")
@click.option("--json", "json_path", type=click.Path(dir_okay=False), default=None, help="Also write the figures here.")
@click.option("--threads", type=click.IntRange(min=1), default=None, help="torch threads (default: torch's).")
@click.option("--no-suites", is_flag=True, help="Skip the quick-suite run and the eval_stride comparison.")
@click.option("--no-probe", is_flag=True, help="Skip the paper-scale peak-RSS probe run.")
@device_option
def bench_command(smoke, json_path, threads, no_suites, no_probe, device) -> None:
    """Measure the engine against the reference loops; estimate the paper suite's cost."""
    from fewshotgait.bench.runner import command

    command(stdout, smoke=smoke, json_path=json_path, threads=threads, suites=False if no_suites else None,
            probe=False if no_probe else None, device=device)
