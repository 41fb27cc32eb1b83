"""``plot lds RUN_DIR``: the learned global dLDS units of a stored run, as a picture."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from dldsctl.errors import UsageError
from dldsctl.figures.plots import plot_lds_units
from dldsctl.files import ensure_writable_dir
from dldsctl.storage.trained import load_trained


def draw_units(run_dir: Path, out: Path | None) -> Path:
    """lds.png (into ``out``, default the run directory): each unit's x–y vector field
    ẏ = R_j (y − g), its eigenvalues and a few trajectories; UsageError for a run without
    global units (ppo, ppo-multi, ndp, olds)."""
    cfg, policy, _ = load_trained(run_dir)
    if not policy.lds_parameters():
        raise UsageError(f"{run_dir}: a '{cfg['algo']}' run has no global dLDS units to draw")
    with torch.no_grad():
        r = policy.lds_matrices().double().numpy()
    eigenvalues = [sorted(np.linalg.eigvals(rj).real) for rj in r]
    target = ensure_writable_dir(out or run_dir, "output directory ") / "lds.png"
    title = f"{cfg['task']} {cfg['variant']} seed {cfg['seed']}: learned dLDS units (x–y plane)"
    plot_lds_units(r, eigenvalues, target, title)
    return target
