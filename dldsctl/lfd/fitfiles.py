"""The files of a demonstration fit: fit.json (per unit: segment, goal, eigenvalues, R, errors,
and the closed-form fit), fit.npz (Q, Λ, R and the parameters of every unit) and fit.png (the
picture)."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from dldsctl.files import ensure_writable_dir, write_set
from dldsctl.lfd.fitting import Extraction
from dldsctl.lfd.picture import plot_extraction
from dldsctl.maths import lds

#: The parameters of Eq. 16-17 that fit.npz holds per unit (a policy's units start from them).
UNIT_PARAMETERS = ("left", "log_sigma", "right", "lam")


def _eig_list(r: np.ndarray) -> list:
    eig = np.linalg.eigvals(r)
    if np.all(np.abs(eig.imag) < 1e-12):
        return sorted(float(e) for e in eig.real)
    return [[float(e.real), float(e.imag)] for e in eig]


def to_json(ex: Extraction) -> dict:
    """The fit.json document (its fields: `dldsctl extract --help`)."""
    rows, dim = ex.y.shape
    units = []
    for j, u in enumerate(ex.units):
        ls = ex.least_squares[j]
        units.append(
            {
                "start": u.start,
                "end": u.end,
                "goal": u.goal.tolist(),
                **({"goals": u.goals.tolist()} if len(ex.ys) > 1 else {}),
                "eigenvalues": sorted(float(e) for e in u.eigenvalues),
                "R": u.r.tolist(),
                "one_step_mse": u.one_step_mse,
                "rollout_mse": u.rollout_mse,
                "least_squares": {
                    "R": ls.tolist(),
                    "eigenvalues": _eig_list(ls),
                    "stable": lds.is_stable(ls),
                    "one_step_mse": ex.least_squares_mse(j),
                },
            }
        )
    return {
        "demo": ex.demo,
        "demos": len(ex.ys),
        "T": rows,
        "dim": dim,
        "loss": ex.loss,
        "seconds": ex.seconds,
        "total_one_step_mse": ex.total_one_step_mse(),
        "total_rollout_mse": ex.total_rollout_mse(),
        "units": units,
    }


def write_fit(ex: Extraction, out: Path) -> list[Path]:
    """Write fit.json, fit.npz and fit.png into ``out``; returns the paths written.

    Everything is computed (and checked finite) before the first file is written, and the
    three are written as one set (``files.write_set``): a failure leaves the old set as it
    was, never a mix of new and old files.
    """
    document = json.dumps(to_json(ex), indent=2, allow_nan=False).encode()
    arrays = io.BytesIO()
    np.savez(
        arrays,
        Q=np.stack([u.q for u in ex.units]),
        Lambda=np.stack([u.lam for u in ex.units]),
        R=np.stack([u.r for u in ex.units]),
        **{name: np.stack([u.params[name] for u in ex.units]) for name in UNIT_PARAMETERS},
        segments=np.array([[u.start, u.end] for u in ex.units]),
    )
    picture = io.BytesIO()
    plot_extraction(ex, picture)
    ensure_writable_dir(out, "output directory ")
    paths = [out / "fit.json", out / "fit.npz", out / "fit.png"]
    write_set(dict(zip(paths, (document, arrays.getvalue(), picture.getvalue()), strict=True)))
    return paths
