"""Figures: the demonstration fit of `extract` (and, later, the paper's figure recipes)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

if TYPE_CHECKING:
    from dldsctl.extraction import Extraction


def plot_extraction(ex: Extraction, path: Path) -> None:
    """Demo vs open-loop reconstruction: one panel per axis over time, and a spatial view."""
    rows, dim = ex.y.shape
    shown = min(dim, 3)
    fig = plt.figure(figsize=(4 * (shown + 1), 3.6))
    colors = plt.get_cmap("tab10")
    axes = [fig.add_subplot(1, shown + 1, i + 1) for i in range(shown)]
    spatial = fig.add_subplot(1, shown + 1, shown + 1, projection="3d" if dim >= 3 else None)
    t = range(rows)
    for i, ax in enumerate(axes):
        ax.plot(t, ex.y[:, i], color="black", lw=1.5, label="demo")
        ax.set_title(f"axis {i}")
        ax.set_xlabel("step")
    xyz = [ex.y[:, i] for i in range(min(dim, 3))]
    spatial.plot(*xyz, color="black", lw=1.5, label="demo")
    for j, u in enumerate(ex.units):
        recon = ex.rollout(j)
        steps = range(u.start, u.end + 1)
        c = colors(j % 10)
        for i, ax in enumerate(axes):
            ax.axvspan(u.start, u.end, color=c, alpha=0.08)
            ax.plot(steps, recon[:, i], color=c, ls="--", lw=1.5, label=f"unit {j}")
        spatial.plot(
            *[recon[:, i] for i in range(min(dim, 3))], color=c, ls="--", label=f"unit {j}"
        )
        spatial.scatter(*[[u.goal[i]] for i in range(min(dim, 3))], color=c, marker="x")
    axes[0].legend(fontsize=7)
    spatial.set_title("spatial view (x = goal)")
    fig.suptitle(f"dLDS extraction of {ex.demo}: {len(ex.units)} unit(s), open-loop reconstruction")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
