"""Plots as PNG (matplotlib, headless)."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_recall_curves(curves: dict[str, tuple[np.ndarray, np.ndarray]], path: str | Path,
                       xlabel: str = "ADD(-S) threshold / diameter") -> None:
    """Recall vs threshold, one line per entry."""
    from ..data.io import atomic_path

    plt = _plt()
    fig, ax = plt.subplots(figsize=(5, 3.6), dpi=110)
    for name, (th, r) in curves.items():
        ax.plot(th, r, label=name)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("recall")
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp)
    plt.close(fig)
