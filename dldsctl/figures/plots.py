"""Pictures of the figure commands: the paper's success-rate panels and a run's learned units."""

from __future__ import annotations

import io
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from dldsctl.figures.spec import metric_labels  # noqa: E402
from dldsctl.files import write_atomic  # noqa: E402


def plot_figure(
    title: str,
    metric: str,
    panels: dict[str, list[tuple[str, object]]],
    path_stem: Path,
) -> list[Path]:
    """One panel per task, a line per variant (mean over seeds) with its 95% bootstrap band.

    ``panels`` maps task → [(label, Curve)]; writes <stem>.png and <stem>.pdf.
    """
    n = len(panels)
    cols = min(n, 4)
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.4 * rows), squeeze=False)
    ylabel = metric_labels()[metric]
    for ax, (task, lines) in zip(axes.flat, panels.items(), strict=False):
        for i, (label, c) in enumerate(lines):
            color = plt.get_cmap("tab10")(i % 10)
            seeds = f"{c.seeds} seed" + ("" if c.seeds == 1 else "s")
            ax.plot(c.episodes, c.mean, color=color, lw=1.6, label=f"{label} ({seeds})")
            ax.fill_between(c.episodes, c.low, c.high, color=color, alpha=0.2, lw=0)
        ax.set_title(task.removesuffix("-v3"))
        ax.set_xlabel("environment episodes")
        ax.set_ylabel(ylabel)
        if metric.endswith("success_rate"):
            ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    fig.suptitle(title)
    fig.tight_layout()
    return save_png_pdf(fig, path_stem, dpi=110)


def save_png_pdf(fig, stem: Path, dpi: int) -> list[Path]:
    """``stem``.png and ``stem``.pdf of ``fig`` (then closed); the PDF without a creation
    date, so that the same runs redraw to the same bytes."""
    paths = [stem.with_suffix(".png"), stem.with_suffix(".pdf")]
    for p in paths:
        metadata = {"CreationDate": None} if p.suffix == ".pdf" else None
        save_atomic(fig, p, dpi=dpi, metadata=metadata)
    plt.close(fig)
    return paths


def save_atomic(fig, path: Path, **options) -> None:
    """``fig`` written to ``path`` whole or not at all, never through a link (its format from
    the suffix): a reader never sees half a picture, and a link planted there is refused."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format=path.suffix.lstrip("."), **options)
    write_atomic(path, buffer.getvalue())


def plot_lds_units(r: np.ndarray, eigenvalues: list, path: Path, title: str) -> None:
    """Each unit's vector field ẏ = R (y − g) in the x–y plane (g at the origin), with its
    eigenvalues and a few integrated trajectories."""
    from dldsctl.maths.lds import open_loop_rollout  # torch: only this picture needs it

    n = r.shape[0]
    fig, axes = plt.subplots(1, n, figsize=(3.8 * n, 3.8), squeeze=False)
    grid = np.linspace(-1, 1, 15)
    gx, gy = np.meshgrid(grid, grid)
    for j, ax in enumerate(axes.flat):
        rj = r[j]
        pts = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)
        vel = pts @ rj.T
        ax.quiver(gx, gy, vel[:, 0].reshape(gx.shape), vel[:, 1].reshape(gx.shape), alpha=0.6)
        for angle in np.linspace(0, 2 * np.pi, 6, endpoint=False):
            y0 = np.array([np.cos(angle), np.sin(angle), 0.0])
            traj = open_loop_rollout(rj, y0, np.zeros(3), 60)
            ax.plot(traj[:, 0], traj[:, 1], lw=1.2)
        ax.scatter([0], [0], marker="*", s=80, color="black", zorder=3)
        eig = ", ".join(f"{e:.2f}" for e in sorted(eigenvalues[j]))
        ax.set_title(f"unit {j}: eig {eig}", fontsize=9)
        ax.set_aspect("equal")
        ax.set_xlim(-1.1, 1.1)
        ax.set_ylim(-1.1, 1.1)
    fig.suptitle(title)
    fig.tight_layout()
    save_atomic(fig, path, dpi=110)
    plt.close(fig)
