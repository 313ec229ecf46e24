"""What every command group shares: the console, the one-line error, the click group class that
turns bad input into exit 2, and the option blocks several commands repeat."""
from __future__ import annotations

import contextlib
import signal
import sys
import threading
import traceback

import click
from rich.console import Console

from fewshotgait.errors import FewShotGaitError

# Tables are wide: when output goes to a file or pipe, do not wrap them at rich's default 80.
stdout = Console(width=None if sys.stdout.isatty() else 160)


def fail(message: str) -> None:
    # Plain print: rich would wrap long lines and read markup in paths.
    print(f"fewshotgait: error: {message}", file=sys.stderr)


class Terminated(BaseException):
    """SIGTERM, raised where the main thread is (as Ctrl-C raises KeyboardInterrupt), so that a run's
    clean-up (its pool's workers ended, its lock released) happens before the process exits."""


def _raise_terminated(signum, frame):
    raise Terminated()


@contextlib.contextmanager
def sigterm_raises():
    """SIGTERM raises Terminated for the duration, where its handler is the default (a host that set
    its own keeps it) and this is the main thread (only it may set handlers)."""
    if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGTERM) != signal.SIG_DFL:
        yield
        return
    signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)


class Group(click.Group):
    """A click group whose errors are one line and exit 2."""

    def main(self, args=None, prog_name=None, **extra):
        debug = "--debug" in (sys.argv[1:] if args is None else args)
        try:
            with sigterm_raises():
                return super().main(args=args, prog_name=prog_name, standalone_mode=False, **extra)
        except click.exceptions.Exit as exc:
            sys.exit(exc.exit_code)
        except click.Abort:
            fail("interrupted")
            sys.exit(130)
        except Terminated:
            fail("terminated (SIGTERM); what was complete is kept, and the same command resumes")
            sys.exit(143)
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


def options(*decorators):
    """Several click options as one decorator, listed in `--help` in the order given."""
    def apply(command):
        for decorator in reversed(decorators):
            command = decorator(command)
        return command
    return apply


def suite_option(default: str):
    return click.option("--suite", default=default, show_default=True,
                        help="A suite name (see `fewshotgait suites`) or a .toml path.")


def set_option(help: str):
    return click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE", help=help)


def data_dir_option(help: str):
    return click.option("--data", "data_dir", type=click.Path(file_okay=False), default=None, help=help)


seed_option = click.option("--seed", type=int, default=None, help="The suite seed (run.seed).")


def out_dir_option(help: str):
    return click.option("--out", "out_dir", type=click.Path(file_okay=False), default=None, help=help)


def force_option(help: str):
    return click.option("--force", is_flag=True, help=help)


def tuned_dir_option(help: str):
    return click.option("--tuned-dir", default=None, type=click.Path(file_okay=False), help=help)


class ThreadCount(click.ParamType):
    """--threads: a count >= 1, or "auto" (the process's own count)."""

    name = "N|auto"

    def convert(self, value, param, ctx):
        if value == "auto" or isinstance(value, int):
            return value
        try:
            count = int(value)
        except ValueError:
            count = 0
        if count < 1:
            self.fail(f"{value!r} is not a count >= 1 or 'auto'", param, ctx)
        return count


def threads_option(command):
    return click.option("--threads", type=ThreadCount(), default=None,
                        help="Shorthand for --set run.threads=N: torch's threads in this process and in every worker"
                             " (default 1: with --executor auto, one one-thread worker per core; 'auto': the process's"
                             " own count). The count changes the records' low bits (docs/PERFORMANCE.md).")(command)


def executor_options(executor_help: str, address_help: str):
    """--executor, --workers, --address and --threads: where a run's cells run, and on how many threads."""
    return options(
        click.option("--executor", type=click.Choice(["auto", "local", "processes", "ray"]), default="auto",
                     show_default=True, help=executor_help + " auto: a pool of one worker per core on a CPU with"
                     " several cores, this process on a GPU or one core, Ray with --address; $FEWSHOTGAIT_EXECUTOR"
                     " names another default. Records are the same on every executor."),
        click.option("--workers", type=click.IntRange(min=1), default=None,
                     help="Workers for a pool or Ray (default: the cores this process may use)."),
        click.option("--address", default=None, help=address_help),
        threads_option)


print_config_option = click.option(
    "--print-config", is_flag=True,
    help="Print the fully resolved configuration as TOML (each fine-tuning lr with its source) and exit,"
         " writing nothing.")


def print_resolved(config: dict, registry: dict, command: str, suite: str, overrides, tuned_dir=None,
                   header=()) -> None:
    """--print-config: the TOML on stdout (plain: rich would read brackets as markup), nothing written."""
    from fewshotgait.config import read_suite
    from fewshotgait.workflows.preview import render

    click.echo(render(config, registry, command, str(read_suite(suite)[1]), overrides, tuned_dir, header), nl=False)


def budget_option(help: str):
    return click.option("--budget", type=click.IntRange(min=1), default=None, help=help)


def precision_option(command):
    # Choices spelled out (not imported) so `--help` does not load torch; config validates too.
    return click.option("--precision", type=click.Choice(["fp32", "bf16"]), default=None,
                        help="Shorthand for --set run.precision=...: bf16 runs matrix products under"
                             " autocast (faster with AMX/AVX512-BF16 or on a GPU; docs/PERFORMANCE.md).")(command)


def device_option(command):
    return click.option("--device", type=click.Choice(["auto", "cpu", "cuda"]), default=None,
                        help="Shorthand for --set run.device=...: auto (the default) takes CUDA when torch sees a"
                             " GPU, else the CPU (docs/PERFORMANCE.md, GPU).")(command)


def with_precision(overrides, precision, device=None, threads=None) -> list[str]:
    """The --set overrides with --precision, --device and --threads appended."""
    return (list(overrides) + ([f"run.precision={precision}"] if precision else [])
            + ([f"run.device={device}"] if device else []) + ([f"run.threads={threads}"] if threads else []))


def with_budget(overrides, precision, budget, device=None, threads=None) -> list[str]:
    """The --set overrides with --precision, --device, --threads and --budget (tune.budget) appended."""
    return (with_precision(overrides, precision, device, threads)
            + ([f"tune.budget={budget}"] if budget is not None else []))


def report_failures(failures: list[dict], last_line: str) -> None:
    """Failed cells on stderr, one line each, then `last_line`; exit 1 (the others are complete)."""
    if failures:
        for failure in failures:
            print(f"fewshotgait: failed: cell {failure['cell']}: {failure['error']}", file=sys.stderr)
        print(f"fewshotgait: {len(failures)} cell(s) {last_line}", file=sys.stderr)
        sys.exit(1)
