"""What `fewshotgait tune-lr` shows and writes of a tuned method: the probe table (rich for the
terminal, markdown for probes-<m>.md) and the figure tune-<m>.png."""
from __future__ import annotations

import math
from pathlib import Path

from fewshotgait.tuning.search import TuneResult, surrogate

COLUMNS = ("#", "kind", "lr", "log10 lr", "objective", "phase acc", "mode acc", "incline RMSE", "s")


def probe_rows(result: TuneResult) -> list[list[str]]:
    rows = []
    for p in result.probes:
        m = p.metrics
        rmse = m.get("incline_rmse")
        rows.append([f"{p.index + 1}{' *' if p is result.best else ''}", p.kind, f"{p.lr:.3g}", f"{p.log10_lr:.3f}",
                     f"{p.objective:.4f}", f"{m.get('phase_accuracy', math.nan):.3f}",
                     f"{m.get('mode_accuracy', math.nan):.3f}",
                     "nan" if rmse is None or not math.isfinite(rmse) else f"{rmse:.2f}", f"{p.seconds:.1f}"])
    return rows


def caption(result: TuneResult) -> str:
    return (f"best ({result.method}): lr {result.best.lr:.3g} (probe {result.best.index + 1}), objective"
            f" {result.best.objective:.4f}; default lr {result.default_lr:g}. Objective: {result.objective}."
            f" {result.evaluated} probes evaluated, {result.replayed} replayed from the log.")


def probe_table(result: TuneResult):
    """Every probe, the best marked (*), as a rich Table."""
    from rich.table import Table

    table = Table(title=f"tune-lr {result.method}: {len(result.probes)} probes", caption=caption(result))
    for column in COLUMNS:
        table.add_column(column, justify="left" if column == "kind" else "right")
    for row, p in zip(probe_rows(result), result.probes):
        table.add_row(*row, style="bold green" if p is result.best else None)
    return table


def markdown_table(result: TuneResult) -> str:
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "|".join("---" for _ in COLUMNS) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in probe_rows(result)]
    return "\n".join(lines) + "\n\n" + caption(result)


def tuning_figure(result: TuneResult, path: Path, bounds: tuple[float, float], xi: float, suite: str) -> None:
    """Every probe's objective against log10(lr), the best circled, under the Gaussian process
    posterior fitted on all of them."""
    from fewshotgait.report.plots import plot_tuning

    curve = surrogate(result.probes, bounds, xi)
    plot_tuning([p.to_json() for p in result.probes], result.best.index, path, bounds, curve,
                title=f"{suite} / {result.method}: tuned lr {result.best.lr:.3g} (default {result.default_lr:g})",
                y_label="objective (" + result.objective.split(" at ")[0] + ")")
