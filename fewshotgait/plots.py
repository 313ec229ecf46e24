"""Figures (PNG, matplotlib Agg): S1/S2 curves with CI bands (paper Fig. 4), gait-phase
confusion heatmaps (Fig. 5), and a recording's channels with its phases shaded."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .atomic import atomic_path  # noqa: E402
from .metrics import METRIC_TITLES  # noqa: E402
from .schema import PHASES  # noqa: E402


def save(fig, path: Path) -> Path:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=130, bbox_inches="tight", format="png")
    plt.close(fig)
    return path


def plot_curves(table, path: Path, x_label: str) -> Path:
    """One panel per metric: mean line and 95% CI band across subjects, one colour per method."""
    metrics = list(table.cells)
    fig, axes = plt.subplots(1, len(metrics), figsize=(4.6 * len(metrics), 3.6))
    for ax, metric in zip(np.atleast_1d(axes), metrics):
        for method in table.methods:
            cells = table.cells[metric][method]
            xs = [x for x in table.columns if cells.get(x, {}).get("mean") is not None]
            mean = np.array([cells[x]["mean"] for x in xs])
            lo = np.array([cells[x]["lo"] for x in xs])
            hi = np.array([cells[x]["hi"] for x in xs])
            (line,) = ax.plot(xs, mean, marker="o", label=method)
            ax.fill_between(xs, lo, hi, color=line.get_color(), alpha=0.18, linewidth=0)
        ax.set_title(METRIC_TITLES[metric])
        ax.set_xlabel(x_label)
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[0].legend(fontsize=8)
    fig.suptitle(f"{table.title}: mean and 95% CI across subjects")
    return save(fig, path)


def plot_confusions(confusion: dict, point: dict, path: Path) -> Path:
    methods = list(confusion)
    fig, axes = plt.subplots(1, len(methods), figsize=(3.2 * len(methods), 3.4), squeeze=False)
    for ax, method in zip(axes[0], methods):
        counts = np.asarray(confusion[method], dtype=np.float64)
        share = counts / np.maximum(counts.sum(axis=1, keepdims=True), 1)
        ax.imshow(share, vmin=0, vmax=1, cmap="Blues")
        for i in range(len(PHASES)):
            for j in range(len(PHASES)):
                ax.text(j, i, f"{share[i, j]:.2f}", ha="center", va="center", fontsize=8,
                        color="white" if share[i, j] > 0.6 else "black")
        ax.set_xticks(range(len(PHASES)), PHASES)
        ax.set_yticks(range(len(PHASES)), PHASES)
        ax.set_title(method)
        ax.set_xlabel("predicted")
    axes[0][0].set_ylabel("true")
    fig.suptitle(f"Gait-phase confusion ({point['calibration_seconds']:g} s calibration, {point['steps']} steps),"
                 " row-normalised; counts summed over folds")
    return save(fig, path)
