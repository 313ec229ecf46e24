"""Tables for people (rich) and for papers (tabulate, LaTeX)."""
from __future__ import annotations

from rich.console import Console
from rich.table import Table

from .schema import MODES, PHASES


def print_data_summary(console: Console, summary: dict) -> None:
    console.print(f"[bold]{summary['name']}[/bold]: {summary['subjects']} subjects, {summary['trials']} trials,"
                  f" {summary['frames']} frames ({summary['seconds']:.0f} s) at {summary['fs_hz']:g} Hz;"
                  f" channels {', '.join(summary['channels'])}")
    table = Table(title="Trials / seconds per subject and mode")
    table.add_column("subject")
    for mode in MODES:
        table.add_column(mode, justify="right")
    for subject, cells in summary["by_subject_mode"].items():
        row = [subject]
        for mode in MODES:
            cell = cells.get(mode)
            row.append(f"{cell['trials']} / {cell['seconds']:.0f} s" if cell else "-")
        table.add_row(*row)
    console.print(table)
    shares = Table(title="Gait-phase share of frames per mode")
    shares.add_column("mode")
    for phase in PHASES:
        shares.add_column(phase, justify="right")
    for mode, share in summary["phase_share_by_mode"].items():
        shares.add_row(mode, *(f"{share[p]:.1%}" for p in PHASES))
    console.print(shares)


def print_methods(console: Console, entries: dict) -> None:
    table = Table(title="Adaptation methods")
    for column in ("name", "package", "version", "fine-tuning lr", "description"):
        table.add_column(column)
    for entry in entries.values():
        if entry.method is None:
            table.add_row(entry.name, entry.package, entry.version, "", f"[red]broken[/red]: {entry.error}")
        else:
            lr = entry.method.default_lr
            table.add_row(entry.name, entry.package, entry.version, "none" if lr is None else f"{lr:g}",
                          entry.description)
    console.print(table)
