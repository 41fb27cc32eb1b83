"""The picture of a demonstration fit: the demo against each unit's open-loop reconstruction."""

from __future__ import annotations

from pathlib import Path
from typing import BinaryIO

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from dldsctl.lfd.fitting import Extraction  # noqa: E402


def plot_extraction(ex: Extraction, path: Path | BinaryIO) -> None:
    """Demo vs open-loop reconstruction: one panel per axis over time, and a spatial view
    (x–y, or x–y–z for a demo of 3 or more dimensions; none for a one-dimensional demo)."""
    rows, dim = ex.y.shape
    shown = min(dim, 3)
    panels = shown + (dim >= 2)
    fig = plt.figure(figsize=(4 * panels, 3.6))
    colors = plt.get_cmap("tab10")
    axes = [fig.add_subplot(1, panels, i + 1) for i in range(shown)]
    spatial = (
        fig.add_subplot(1, panels, panels, projection="3d" if dim >= 3 else None)
        if dim >= 2
        else None
    )
    t = range(rows)
    for i, ax in enumerate(axes):
        ax.plot(t, ex.y[:, i], color="black", lw=1.5, label="demo")
        ax.set_title(f"axis {i}")
        ax.set_xlabel("step")
    xyz = [ex.y[:, i] for i in range(min(dim, 3))]
    if spatial is not None:
        spatial.plot(*xyz, color="black", lw=1.5, label="demo")
    for j, u in enumerate(ex.units):
        recon = ex.rollout(j)
        steps = range(u.start, u.end + 1)
        c = colors(j % 10)
        for i, ax in enumerate(axes):
            ax.axvspan(u.start, u.end, color=c, alpha=0.08)
            ax.plot(steps, recon[:, i], color=c, ls="--", lw=1.5, label=f"unit {j}")
        if spatial is not None:
            spatial.plot(
                *[recon[:, i] for i in range(min(dim, 3))], color=c, ls="--", label=f"unit {j}"
            )
            spatial.scatter(*[[u.goal[i]] for i in range(min(dim, 3))], color=c, marker="x")
    axes[0].legend(fontsize=7)
    if spatial is not None:
        spatial.set_title("spatial view (x = goal)")
    fig.suptitle(f"dLDS extraction of {ex.demo}: {len(ex.units)} unit(s), open-loop reconstruction")
    fig.tight_layout()
    fig.savefig(path, dpi=110, format="png")
    plt.close(fig)
