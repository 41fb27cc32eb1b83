"""Learning from demonstration (§4.2, Algorithm 1): fit n dLDS units to a demo, each beside the
closed-form least squares of Eq. 6. Maths only; ``fitfiles`` writes the results."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from dldsctl.errors import UsageError
from dldsctl.maths import lds


@dataclass
class Extraction:
    """The units fitted to one demo, each with its closed-form (Eq. 6) counterpart."""

    demo: str
    y: np.ndarray
    units: list[lds.UnitFit]
    least_squares: list[np.ndarray]
    seconds: float

    def least_squares_mse(self, j: int) -> float:
        unit = self.units[j]
        seg = torch.as_tensor(self.y[unit.start : unit.end + 1])
        r = torch.as_tensor(self.least_squares[j])
        return float(lds.one_step_mse(r, seg, seg[-1]))

    def rollout(self, j: int) -> np.ndarray:
        """Open-loop reconstruction of unit j's segment from its first point (Eq. 7)."""
        u = self.units[j]
        return lds.open_loop_rollout(u.r, self.y[u.start], u.goal, u.end - u.start)

    def rollout_mse(self, j: int) -> float:
        u = self.units[j]
        return float(((self.rollout(j) - self.y[u.start : u.end + 1]) ** 2).mean())

    def total_one_step_mse(self) -> float:
        """One-step MSE over all transitions of the demo, each predicted by its unit."""
        sq, count = 0.0, 0
        for u in self.units:
            n = u.end - u.start
            sq += u.one_step_mse * n
            count += n
        return sq / count


def extract(
    y: np.ndarray, demo: str, units: int, segment: str, steps: int, lr: float, seed: int = 0
) -> Extraction:
    """Segment the demo (Eq. 15 or automatic breakpoints) and fit one unit per segment."""
    rows, dim = y.shape
    if units < 1:
        raise UsageError(f"--units must be at least 1, got {units}")
    need = lds.min_segment_rows(dim)
    if units * (need - 1) + 1 > rows:
        raise UsageError(
            f"{units} units need at least {units * (need - 1) + 1} rows of a {dim}-d demo, "
            f"it has {rows}"
        )
    try:
        lds.least_squares_lds(y)
    except lds.SingularTrajectoryError as exc:
        raise UsageError(f"{demo}: {exc}") from None
    if segment == "equal":
        segments = lds.equal_segments(rows, units)
    elif segment == "auto":
        segments = lds.auto_segments(y, units)
    else:
        raise UsageError(f"--segment must be 'equal' or 'auto', got '{segment}'")
    start = time.perf_counter()
    fits = lds.fit_units(segments, y, steps=steps, lr=lr, seed=seed)
    seconds = time.perf_counter() - start
    closed = []
    for a, b in segments:
        try:
            closed.append(lds.least_squares_lds(y[a : b + 1]))
        except lds.SingularTrajectoryError:
            seg = y[a : b + 1]
            x, d = seg[:-1] - seg[-1], seg[1:] - seg[:-1]
            closed.append(np.linalg.lstsq(x, d, rcond=None)[0].T)  # minimum-norm fallback
    ex = Extraction(demo=demo, y=y, units=fits, least_squares=closed, seconds=seconds)
    check_finite(ex)
    return ex


def check_finite(ex: Extraction) -> None:
    """UsageError when the fit produced NaN or infinite numbers (nothing is written then)."""
    numbers = [ex.total_one_step_mse()] + [ex.rollout_mse(j) for j in range(len(ex.units))]
    for u in ex.units:
        numbers += [*u.r.ravel(), *u.q.ravel(), *u.lam.ravel(), *u.goal, u.one_step_mse]
    if not np.all(np.isfinite(numbers)):
        scale = float(np.abs(ex.y).max())
        raise UsageError(
            f"{ex.demo}: the fit gave NaN or infinite numbers (the demo's values reach "
            f"{scale:.3g}; dLDS expects positions in metres, of order 1)"
        )


@dataclass
class ExtractionTiming:
    """A one-unit extraction of a demo, timed after a warm-up (``bench --extract-demo``)."""

    rows: int
    seconds: float
    one_step_mse: float
    least_squares_mse: float
    least_squares_stable: bool


def time_extraction(y: np.ndarray, demo: str) -> ExtractionTiming:
    """Fit one unit to ``y`` with the defaults of ``extract`` (200 L-BFGS evaluations) and
    time it, after a short warm-up fit (torch's first calls are slow)."""
    extract(y[: min(len(y), 50)], "warm-up", 1, "equal", 50, 1.0)
    start = time.perf_counter()
    ex = extract(y, demo, 1, "equal", 200, 1.0)
    seconds = time.perf_counter() - start
    return ExtractionTiming(
        len(y),
        seconds,
        ex.units[0].one_step_mse,
        ex.least_squares_mse(0),
        lds.is_stable(ex.least_squares[0]),
    )
