"""Tables for people (rich) and for papers (tabulate, LaTeX)."""
from __future__ import annotations

from rich.console import Console
from rich.table import Table

from fewshotgait.data.schema import MODES, PHASES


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


def print_serving(console: Console, summary: dict) -> None:
    """`data validate`: how many subjects and trials can serve each calibration length."""
    table = Table(title=f"Who can serve each calibration length (window {summary['window']} frames, plus"
                        f" {summary['min_evaluation_seconds']:g} s of evaluation)")
    for column in ("calibration", "subjects", "trials", "left out"):
        table.add_column(column, justify="left" if column == "left out" else "right")
    for row in summary["calibration"]:
        table.add_row(f"{row['calibration_seconds']:g} s", f"{row['subjects']} / {summary['subjects']}",
                      f"{row['trials']} / {summary['trials']}", ", ".join(row["subjects_left_out"]) or "-")
    console.print(table)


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


# ------------------------------------------------------------------------------- result tables
def fmt_interval(cell: dict | None, metric: str) -> str:
    if not cell or cell.get("mean") is None:
        return "-"
    digits = 2 if metric == "incline_rmse" else 3
    if cell.get("half_width") is None:  # an asymmetric interval (bootstrap): its bounds
        return f"{cell['mean']:.{digits}f} [{cell['lo']:.{digits}f}, {cell['hi']:.{digits}f}]"
    return f"{cell['mean']:.{digits}f} ± {cell['half_width']:.{digits}f}"


def fmt_column(value) -> str:
    return f"{value:g}" if isinstance(value, (int, float)) else str(value)


def table_rows(table, decorate):
    """Rows (metric title, method, cells...) with `decorate(text, rank)` applied to best/second."""
    from fewshotgait.harness.metrics import METRIC_TITLES

    rows = []
    for metric, by_method in table.cells.items():
        ranks = {c: table.ranks(metric, c) for c in table.columns}
        for i, method in enumerate(table.methods):
            cells = [decorate(fmt_interval(by_method[method].get(c), metric), ranks[c].get(method))
                     for c in table.columns]
            rows.append([METRIC_TITLES[metric] if i == 0 else "", method, *cells])
    return rows


def print_result_tables(console: Console, built: dict, protocol: str) -> None:
    from rich import box

    for table in built["tables"].values():
        rich_table = Table(title=f"{table.title} — protocol '{protocol}' — mean and 95% CI", box=box.SIMPLE_HEAVY,
                           caption="bold: best, underlined: second" + (
                               "; " + " ".join(table.notes) if table.notes else ""))
        rich_table.add_column("metric")
        rich_table.add_column("method")
        for c in table.columns:
            rich_table.add_column(fmt_column(c), justify="right")
        deco = {1: "[bold]{}[/bold]", 2: "[underline]{}[/underline]"}
        metric_count = len(table.cells)
        for index, row in enumerate(table_rows(table, lambda t, r: deco[r].format(t) if r in deco else t)):
            rich_table.add_row(*row, end_section=(index + 1) % len(table.methods) == 0 and index + 1 < metric_count * len(table.methods))
        console.print(rich_table)
    print_confusion(console, built)
    print_summary(console, built)
    print_deployment(console, built)
    print_failures(console, built)


def print_deployment(console: Console, built: dict) -> None:
    from fewshotgait.harness import deployment

    if not built.get("deployment"):
        return
    headers, rows = deployment.rows(built["deployment"])
    t = Table(title="Deployment cost per method (median over cells)", caption=deployment.CAPTION)
    for i, header in enumerate(headers):
        t.add_column(header, justify="left" if i == 0 else "right")
    for row in rows:
        t.add_row(*row)
    console.print(t)


def print_failures(console: Console, built: dict) -> None:
    """Failed cells and diverged points, listed as such (they are never averaged into a cell)."""
    failed = [r for r in built["failed"] if r["status"] == "failed"]
    diverged = [r for r in built["failed"] if r["status"] == "diverged"]
    if failed:
        t = Table(title=f"[red]Failed cells ({len(failed)})[/red]")
        for column in ("fold", "method", "repeat", "error"):
            t.add_column(column)
        for r in failed:
            t.add_row(r["fold"], r["method"], str(r["repeat"]), r["error"])
        console.print(t)
    if diverged:
        t = Table(title=f"[yellow]Diverged fine-tuning ({len(diverged)} points): left out of every table[/yellow]")
        for column in ("method", "lr", "calibration s", "steps", "points"):
            t.add_column(column)
        groups: dict = {}
        for r in diverged:
            key = (r["method"], r["lr"], r["calibration_seconds"], r["steps"])
            groups[key] = groups.get(key, 0) + 1
        for (method, lr, seconds, steps), count in sorted(groups.items()):
            t.add_row(method, f"{lr:g}", f"{seconds:g}", str(steps), str(count))
        console.print(t)


def print_confusion(console: Console, built: dict) -> None:
    point = built["confusion_point"]
    for method, matrix in built["confusion"].items():
        t = Table(title=f"Gait-phase confusion, {method} ({point['calibration_seconds']:g} s, {point['steps']} steps):"
                        " row-normalised %, counts summed over folds")
        t.add_column("true \\ predicted")
        for p in PHASES:
            t.add_column(p, justify="right")
        for phase, row in zip(PHASES, matrix):
            total = sum(row) or 1
            t.add_row(phase, *(f"{100 * v / total:.1f}" for v in row))
        console.print(t)


def print_summary(console: Console, built: dict) -> None:
    from fewshotgait.harness.metrics import METRIC_TITLES

    summary = built["summary"]
    if not summary:
        return
    t = Table(title=f"Summary at {summary['calibration_seconds']:g} s, {summary['steps']} steps: across subjects,"
                    " Wilcoxon signed-rank p against the best (raw and Holm-adjusted)",
              caption=" ".join(summary.get("notes", [])))
    t.add_column("method")
    for metric in summary["metrics"]:
        t.add_column(METRIC_TITLES[metric], justify="right")
        t.add_column("p", justify="right")
        t.add_column("p (Holm)", justify="right")
    methods = list(next(iter(summary["metrics"].values()))["methods"])
    for method in methods:
        row = [method]
        for metric, block in summary["metrics"].items():
            cell = block["methods"][method]
            row.append(fmt_interval(cell, metric) + (" (best)" if block["best"] == method else ""))
            for key in ("wilcoxon_p_vs_best", "wilcoxon_p_holm"):
                p = cell.get(key)
                row.append("" if p is None else f"{p:.3f}")
        t.add_row(*row)
    console.print(t)


def export_table(table, fmt: str) -> str:
    """A table as markdown, csv or LaTeX text (best bold, second underlined)."""
    headers = ["metric", "method", *map(fmt_column, table.columns)]
    if fmt == "markdown":
        from tabulate import tabulate

        rows = table_rows(table, lambda t, r: {1: f"**{t}**", 2: f"<u>{t}</u>"}.get(r, t))
        caption = "\n\nMean and 95% interval; bold: best, underlined: second. " + " ".join(table.notes)
        return f"### {table.title}\n\n" + tabulate(rows, headers, tablefmt="github") + caption.rstrip() + "\n"
    if fmt == "csv":
        import csv
        import io

        from fewshotgait.harness.metrics import METRIC_TITLES

        out = io.StringIO()
        writer = csv.writer(out)
        writer.writerow(["metric", "method", "column", "mean", "half_width", "lo", "hi", "n", "rank"])
        for metric, by_method in table.cells.items():
            for method in table.methods:
                for c in table.columns:
                    cell = by_method[method].get(c)
                    if cell:
                        writer.writerow([metric, method, fmt_column(c), cell["mean"], cell["half_width"], cell["lo"],
                                         cell["hi"], cell["n"], table.ranks(metric, c).get(method, "")])
        return out.getvalue()
    if fmt == "latex":
        def latex(text, rank):
            text = text.replace("±", r"$\pm$")
            return {1: rf"\textbf{{{text}}}", 2: rf"\underline{{{text}}}"}.get(rank, text)

        lines = [rf"% {table.title}", *(f"% {note}" for note in table.notes), r"\begin{tabular}{ll" + "r" * len(table.columns) + "}", r"\toprule",
                 " & ".join(h.replace("_", r"\_") for h in headers) + r" \\", r"\midrule"]
        for i, row in enumerate(table_rows(table, latex)):
            if i and i % len(table.methods) == 0:
                lines.append(r"\midrule")
            lines.append(" & ".join(row) + r" \\")
        lines += [r"\bottomrule", r"\end{tabular}"]
        return "\n".join(lines) + "\n"
    raise ValueError(fmt)
