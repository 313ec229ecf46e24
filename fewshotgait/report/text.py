"""Plain-text renderings of a report, shared by every output: the cell and column formats, the rows
of a result table, and the files a run folder holds (table_<key>.md / .csv / .tex,
table_deployment.md)."""
from __future__ import annotations

from fewshotgait.results.metrics import metric as metric_entry
from fewshotgait.report import deployment


def fmt_interval(cell: dict | None, metric: str) -> str:
    if not cell or cell.get("mean") is None:
        return "-"
    digits = metric_entry(metric).digits
    if cell.get("half_width") is None:  # an asymmetric interval (bootstrap): its bounds
        return f"{cell['mean']:.{digits}f} [{cell['lo']:.{digits}f}, {cell['hi']:.{digits}f}]"
    return f"{cell['mean']:.{digits}f} ± {cell['half_width']:.{digits}f}"


def fmt_column(value) -> str:
    return f"{value:g}" if isinstance(value, (int, float)) else str(value)


def table_rows(table, decorate):
    """Rows (metric title, method, cells...) with `decorate(text, rank)` applied to best/second."""
    rows = []
    for metric, by_method in table.cells.items():
        ranks = {c: table.ranks(metric, c) for c in table.columns}
        for i, method in enumerate(table.methods):
            cells = [decorate(fmt_interval(by_method[method].get(c), metric), ranks[c].get(method))
                     for c in table.columns]
            rows.append([metric_entry(metric).title if i == 0 else "", method, *cells])
    return rows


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


def deployment_markdown(summary: dict) -> str:
    """table_deployment.md: the per-method deployment cost (report.deployment.summarize)."""
    from tabulate import tabulate

    headers, body = deployment.rows(summary)
    return "### Deployment cost\n\n" + tabulate(body, headers, tablefmt="github") + f"\n\n{deployment.CAPTION}\n"
