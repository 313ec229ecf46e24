"""How a pool's order of jobs would have shaped a finished run: its wall time and when its first
record would have appeared, under the old order (every pre-training queued first, cells behind them)
and under next_entry's (a free worker takes a ready cell first).

    python scripts/pool_schedule.py results/paper-200 --workers 2 --cell-seconds 12.2

It replays the run's own pre-training times (each artifact's `timing.pretrain_s` in its records), in the
order the driver queues them (fold by fold, each fold's methods in the suite's order), and gives each
cell `--cell-seconds` (records carry no cell time: take the adaptation phase's wall time times the
workers over the cells). A model of the schedule, not a measurement: transfer and start-up are left out.
"""
from __future__ import annotations

import argparse
import heapq
import sys
from pathlib import Path

from fewshotgait.harness.executors import next_entry
from fewshotgait.results.run_folder import RunFolder


def jobs_of(records: list[dict]) -> tuple[list[tuple[str, float]], dict[str, int]]:
    """[(artifact, pre-training seconds)] in the driver's order, and the cells each artifact unlocks."""
    order, seconds, cells = [], {}, {}
    for record in records:
        timing = record.get("timing") or {}
        # One artifact per (fold, pre-training seconds): methods that share one pre-training (DE, TL, SFT)
        # read the same pretrain_s on a fold.
        artifact = f"{record['fold']}:{timing.get('pretrain_s')}"
        if artifact not in seconds:
            order.append(artifact)
            seconds[artifact] = float(timing.get("pretrain_s") or 0.0)
        cells.setdefault(artifact, set()).add((record["method"], record["repeat"]))
    return [(a, seconds[a]) for a in order], {a: len(c) for a, c in cells.items()}


def schedule(jobs, cells_of, workers: int, cell_seconds: float, cells_first: bool) -> tuple[float, float]:
    """(wall seconds, seconds to the first record) of a greedy list schedule."""
    entries = [("pretrain", artifact) for artifact, _ in jobs]
    seconds = dict(jobs)
    pending = list(range(len(entries)))
    free = [(0.0, w) for w in range(workers)]
    running: list = []
    first_record, end = None, 0.0

    def take():
        return next_entry(entries, pending) if cells_first else pending.pop(0)

    while pending or running:
        while pending and free:
            start, worker = heapq.heappop(free)
            i = take()
            kind, item = entries[i]
            heapq.heappush(running, (start + (seconds[item] if kind == "pretrain" else cell_seconds), worker, i))
        finish, worker, i = heapq.heappop(running)
        end = max(end, finish)
        kind, item = entries[i]
        if kind == "pretrain":
            for _ in range(cells_of[item]):
                entries.append(("cell", item))
                pending.append(len(entries) - 1)
        elif first_record is None:
            first_record = finish
        heapq.heappush(free, (finish, worker))
    return end, first_record


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run", type=Path)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--cell-seconds", type=float, required=True)
    args = parser.parse_args(argv)
    records = RunFolder(args.run).read_records()
    # The driver's order: fold by fold, the suite's methods in order within a fold.
    methods = RunFolder(args.run).read_manifest()["config"]["run"]["methods"]
    records.sort(key=lambda r: (r["fold"], methods.index(r["method"]), r["repeat"]))
    jobs, cells_of = jobs_of(records)
    print(f"{len(jobs)} pre-training jobs ({sum(s for _, s in jobs) / 60:.1f} min of one worker),"
          f" {sum(cells_of.values())} cells at {args.cell_seconds:g} s, {args.workers} workers")
    for label, cells_first in (("every pre-training queued first", False), ("ready cells first", True)):
        wall, first = schedule(jobs, cells_of, args.workers, args.cell_seconds, cells_first)
        print(f"{label:32s} wall {wall / 60:6.1f} min, first record after {first / 60:5.1f} min")
    return 0


if __name__ == "__main__":
    sys.exit(main())
