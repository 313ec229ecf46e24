"""Every method against one, paired across a run's held-out subjects, at its S3 point.

    python scripts/paired_methods.py RUN [--against de] [--metric phase_accuracy]

Reads RUN/table_s3_subjects.csv (written by `fewshotgait run` and `fewshotgait report RUN`): one
mean per subject and method. For each method: the mean over subjects of (method - against), its 95%
percentile bootstrap across subjects (the reports' own, fewshotgait.report.statistics.bootstrap_interval), how many subjects it is above, and
the two-sided Wilcoxon signed-rank p (scipy). `fewshotgait compare` pairs two runs; this pairs two
methods of one run, for results pages.
"""
from __future__ import annotations

import argparse
import csv
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
from scipy.stats import wilcoxon

from fewshotgait.report.statistics import bootstrap_interval


def per_subject(run: Path, metric: str) -> dict[str, dict[str, float]]:
    table = defaultdict(dict)
    with open(run / "table_s3_subjects.csv", newline="") as handle:
        for row in csv.DictReader(handle):
            # The table's "Average" column is its summary row across subjects, not a subject.
            if row["metric"] == metric and row["mean"] and row["column"] != "Average":
                table[row["method"]][row["column"]] = float(row["mean"])
    return table


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path)
    parser.add_argument("--against", default="de")
    parser.add_argument("--metric", default="phase_accuracy")
    args = parser.parse_args(argv)
    table = per_subject(args.run, args.metric)
    if args.against not in table:
        print(f"paired_methods: {args.run}/table_s3_subjects.csv has no {args.metric} rows for {args.against!r}",
              file=sys.stderr)
        return 2
    base = table[args.against]
    print(f"| method | {args.metric} (mean over subjects) | minus {args.against} [95 % bootstrap] |"
          f" subjects above {args.against} | Wilcoxon p |")
    print("|---|---|---|---|---|")
    for method, scores in table.items():
        subjects = sorted(set(scores) & set(base))
        diff = np.array([scores[s] - base[s] for s in subjects])
        mean = float(np.mean([scores[s] for s in subjects]))
        if method == args.against:
            print(f"| {method} | {mean:.3f} | - | - | - |")
            continue
        interval = bootstrap_interval(diff)
        lo, hi = interval["lo"], interval["hi"]
        p = wilcoxon(diff).pvalue if np.any(diff != 0) else 1.0
        print(f"| {method} | {mean:.3f} | {diff.mean():+.3f} [{lo:+.3f}, {hi:+.3f}] |"
              f" {int((diff > 0).sum())} of {diff.size} | {p:.2g} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
