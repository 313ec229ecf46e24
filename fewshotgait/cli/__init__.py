"""The command line: it parses, delegates to the library, and prints; one module per command group
(data, run, tune, info), the shared options and error handling in cli.common.

Every bad input (FewShotGaitError or a click usage error) becomes one line on stderr and exit
status 2, without a traceback; --debug shows the traceback of a FewShotGaitError too.
"""
from __future__ import annotations

import click

from fewshotgait.cli import info, run, tune
from fewshotgait.cli.common import Group
from fewshotgait.cli.data import data


@click.group(cls=Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--debug", is_flag=True, help="Show tracebacks for input errors too.")
@click.version_option(package_name="fewshotgait")
def main(debug: bool) -> None:
    """Benchmark few-shot adaptation methods for gait-phase and terrain estimation from soft sensors."""


COMMANDS = (data, run.run, run.report_command, run.export_command, run.compare_command, run.reproduce_command,
            tune.tune_lr, info.list_suites_command, info.list_methods, info.bench_command)
for _command in COMMANDS:
    main.add_command(_command)
