"""The in-memory form of a dataset: what the recordings contract and the simulator both produce.

Labels are stored per frame as small integer codes into MODES / PHASES so that windows, tasks and
metrics work on plain arrays; the strings only exist at the file boundary.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

MODES: tuple[str, ...] = ("LW", "RA", "RD", "SA", "SD")
PHASES: tuple[str, ...] = ("G1", "G2", "G3", "G4")
REQUIRED_COLUMNS: tuple[str, ...] = ("subject", "trial", "mode", "phase", "incline_deg")
OPTIONAL_COLUMNS: tuple[str, ...] = ("speed_mps", "time_s")


@dataclass
class Trial:
    """One continuous recording of one subject in one session (a task)."""

    subject: str
    trial: str
    signals: np.ndarray  # (frames, channels) float32, channels in Dataset.channels order
    mode: np.ndarray  # (frames,) int8, index into MODES
    phase: np.ndarray  # (frames,) int8, index into PHASES
    incline_deg: np.ndarray  # (frames,) float32
    speed_mps: np.ndarray | None = None  # (frames,) float32, if recorded
    time_s: np.ndarray | None = None  # (frames,) float64, if recorded
    source: str = "<memory>"  # where it came from, for error messages

    @property
    def frames(self) -> int:
        return int(self.signals.shape[0])

    @property
    def main_mode(self) -> str:
        """The trial's locomotion mode (the most frequent frame label)."""
        return MODES[int(np.bincount(self.mode, minlength=len(MODES)).argmax())]


@dataclass
class Dataset:
    name: str
    fs_hz: float
    channels: tuple[str, ...]
    trials: list[Trial]
    metadata: dict = field(default_factory=dict)

    @property
    def subjects(self) -> list[str]:
        """Subjects in order of first appearance."""
        return list(dict.fromkeys(t.subject for t in self.trials))

    @property
    def frames(self) -> int:
        return sum(t.frames for t in self.trials)

    def trials_of(self, subject: str) -> list[Trial]:
        return [t for t in self.trials if t.subject == subject]
