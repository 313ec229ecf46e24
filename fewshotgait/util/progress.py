"""Progress on stderr: a rich display on a terminal, plain log lines otherwise (CI, pipes)."""
from __future__ import annotations

import sys
import time

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.progress import Progress as RichProgress


class Progress:
    def __init__(self, enabled: bool = True, console: Console | None = None):
        self.enabled = enabled
        self.console = console or Console(stderr=True)
        self.live = enabled and self.console.is_terminal
        self._rich: RichProgress | None = None
        self._cells = self._work = None
        self._last_log = 0.0
        self._cells_done = 0
        self._cells_total = 0

    def __enter__(self):
        if self.live:
            self._rich = RichProgress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                                      TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
                                      console=self.console, transient=False)
            self._rich.__enter__()
        return self

    def __exit__(self, *exc):
        if self._rich is not None:
            self._rich.__exit__(*exc)
            self._rich = None

    def log(self, message: str) -> None:
        if self.enabled:
            if self._rich is not None:
                self._rich.console.print(message, markup=False, highlight=False)
            else:
                print(message, file=sys.stderr, flush=True)

    def start_cells(self, todo: int, total: int) -> None:
        self._cells_total, self._cells_done = todo, 0
        if total > todo:
            self.log(f"resuming: {total - todo} of {total} cells already done")
        if self._rich is not None:
            self._cells = self._rich.add_task("cells", total=todo)

    def cell(self, description: str) -> None:
        if self._rich is not None:
            self._rich.update(self._cells, description=f"cells: {description}")
        else:
            self.log(f"[{self._cells_done + 1}/{self._cells_total}] {description}")

    def cell_done(self) -> None:
        self._cells_done += 1
        if self._rich is not None:
            self._rich.advance(self._cells)

    def callback(self, label: str):
        """A (what, done, total) callback for long inner work such as pre-training."""
        def update(what: str, done: int, total: int) -> None:
            if not self.enabled:
                return
            if self._rich is not None:
                if self._work is None:
                    self._work = self._rich.add_task(label, total=total)
                self._rich.update(self._work, description=f"{label}: {what}", completed=done, total=total)
                if done >= total:
                    self._rich.remove_task(self._work)
                    self._work = None
            elif done >= total or time.monotonic() - self._last_log > 10:
                self._last_log = time.monotonic()
                self.log(f"  {label}: {what} {done}/{total}")
        return update
