"""The deployment cost per method: the median over cells of the blocks that
fewshotgait.harness.deployment measured into the records' timing, and the rows and caption of its
table (rendered by report.text as markdown, report.console and report.html).
"""
from __future__ import annotations

import statistics
from collections import defaultdict

from fewshotgait.harness.deployment import FIELDS

TITLES = {"finetune_step_s": "fine-tuning step", "latency_ms": "latency, 1 window (ms)",
          "parameters": "parameters", "model_bytes": "model size (bytes)"}


def summarize(records: list[dict]) -> dict[str, dict]:
    """Per method: the median over its cells of each deployment measure, and the cell count.

    Records without a deployment block (runs made before it existed, failed cells) are skipped;
    a method with none is absent.
    """
    cells: dict[str, dict[str, dict]] = defaultdict(dict)
    for r in records:
        block = (r.get("timing") or {}).get("deployment")
        if block:
            cells[r["method"]][r.get("cell", (r.get("fold"), r.get("repeat")))] = block
    out = {}
    for method, by_cell in cells.items():
        row = {"cells": len(by_cell)}
        for field in FIELDS:
            values = [b[field] for b in by_cell.values() if b.get(field) is not None]
            row[field] = statistics.median(values) if values else None
        out[method] = row
    return out


def format_value(field: str, value) -> str:
    if value is None:
        return "-"
    if field == "finetune_step_s":
        return f"{value * 1000:.2f} ms"
    if field == "latency_ms":
        return f"{value:.3f}"
    return f"{int(value):,}"


def rows(summary: dict) -> tuple[list[str], list[list[str]]]:
    """Headers and rows of the per-method deployment table (for markdown, rich and HTML)."""
    headers = ["method", *(TITLES[f] for f in FIELDS), "cells"]
    return headers, [[m, *(format_value(f, row[f]) for f in FIELDS), str(row["cells"])]
                     for m, row in summary.items()]


CAPTION = ("Deployment cost per method, the median over cells: one SGD fine-tuning step on a calibration set"
           " (adapt with 1 step minus 0 steps), one window's estimate at batch 1 on the CPU through the method's"
           " predictor (median of 50 calls), trainable parameters and the bytes of every tensor the adapted model"
           " holds. Timings depend on the machine and its load.")
