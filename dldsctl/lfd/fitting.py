"""Learning from demonstration (§4.2, Algorithm 1): fit n dLDS units to one or more demos, each
beside the closed-form least squares of Eq. 6. Maths only; ``fitfiles`` writes the results."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from dldsctl.errors import UsageError
from dldsctl.maths import lds, unit_fit
from dldsctl.maths.unit_fit import UnitFit

#: How a demo is segmented: Eq. 15's equal segments, or automatic breakpoints (one demo).
SEGMENTS = ("equal", "auto")


@dataclass
class Extraction:
    """The units fitted jointly to one or more demos, each unit beside its closed-form (Eq. 6)
    counterpart; ``segments[d][j]`` are the rows of unit j in demo d."""

    demo: str
    ys: list[np.ndarray]
    segments: list[list[tuple[int, int]]]
    units: list[UnitFit]
    least_squares: list[np.ndarray]
    seconds: float
    loss: str = "one-step"

    @property
    def y(self) -> np.ndarray:
        """The first demo (the one the picture shows)."""
        return self.ys[0]

    def pieces(self, j: int) -> list[np.ndarray]:
        """Unit j's segment of every demo."""
        return unit_pieces(self.ys, self.segments, j)

    def least_squares_mse(self, j: int) -> float:
        """One-step MSE (Eq. 13) of the closed-form R over unit j's segments."""
        r = torch.as_tensor(self.least_squares[j])
        sq = [
            float(unit_fit.one_step_mse(r, p, p[-1])) * (len(p) - 1)
            for p in map(torch.as_tensor, self.pieces(j))
        ]
        return sum(sq) / sum(len(p) - 1 for p in self.pieces(j))

    def rollout(self, j: int, demo: int = 0) -> np.ndarray:
        """Open-loop reconstruction of unit j's segment of a demo from its first point (Eq. 7)."""
        u, (a, b) = self.units[j], self.segments[demo][j]
        return lds.open_loop_rollout(u.r, self.ys[demo][a], u.goals[demo], b - a)

    def _total(self, errors: list[float]) -> float:
        counts = [sum(len(p) - 1 for p in self.pieces(j)) for j in range(len(self.units))]
        return sum(e * c for e, c in zip(errors, counts, strict=True)) / sum(counts)

    def total_one_step_mse(self) -> float:
        """One-step MSE over all transitions of all demos, each predicted by its unit."""
        return self._total([u.one_step_mse for u in self.units])

    def total_rollout_mse(self) -> float:
        """Open-loop rollout MSE over all segments of all demos (rows weighted alike)."""
        return self._total([u.rollout_mse for u in self.units])


def unit_pieces(
    ys: list[np.ndarray], segments: list[list[tuple[int, int]]], j: int
) -> list[np.ndarray]:
    """Rows ``start..end`` of unit j in every demo."""
    return [y[s[j][0] : s[j][1] + 1] for y, s in zip(ys, segments, strict=True)]


def _closed_form(pieces: list[np.ndarray]) -> np.ndarray:
    """Eq. 6 over the segments of one unit (stacked, each relative to its own goal); the
    minimum-norm least squares where Eq. 6 is singular."""
    if len(pieces) == 1:
        try:
            return lds.least_squares_lds(pieces[0])
        except lds.SingularTrajectoryError:
            pass
    x = np.concatenate([p[:-1] - p[-1] for p in pieces])
    d = np.concatenate([p[1:] - p[:-1] for p in pieces])
    return np.linalg.lstsq(x, d, rcond=None)[0].T


def extract(
    ys: np.ndarray | list[np.ndarray],
    demo: str,
    units: int,
    segment: str,
    steps: int,
    lr: float,
    seed: int = 0,
    loss: str = "one-step",
) -> Extraction:
    """Segment each demo (Eq. 15, or automatic breakpoints for a single demo) and fit one unit
    per segment, jointly over the demos, minimising ``loss`` (one-step or rollout)."""
    ys = [ys] if isinstance(ys, np.ndarray) else list(ys)
    dim = ys[0].shape[1]
    if units < 1:
        raise UsageError(f"--units must be at least 1, got {units}")
    if loss not in unit_fit.LOSSES:
        raise UsageError(f"--loss must be one of {', '.join(unit_fit.LOSSES)}, got '{loss}'")
    if segment not in SEGMENTS:
        raise UsageError(f"--segment must be one of {', '.join(SEGMENTS)}, got '{segment}'")
    if segment == "auto" and len(ys) > 1:
        raise UsageError(
            f"--segment auto fits one demo; {demo} holds {len(ys)} (use --segment equal)"
        )
    need = lds.min_segment_rows(dim)
    rows = min(len(y) for y in ys)
    if units * (need - 1) + 1 > rows:
        raise UsageError(
            f"{units} units need at least {units * (need - 1) + 1} rows of a {dim}-d demo, "
            f"{'the shortest demo' if len(ys) > 1 else 'it'} has {rows}"
        )
    try:
        lds.least_squares_lds(np.concatenate(ys) if len(ys) > 1 else ys[0])
    except lds.SingularTrajectoryError as exc:
        raise UsageError(f"{demo}: {exc}") from None
    if segment == "equal":
        segments = [lds.equal_segments(len(y), units) for y in ys]
    else:
        segments = [lds.auto_segments(ys[0], units)]
    pieces = [unit_pieces(ys, segments, j) for j in range(units)]
    start = time.perf_counter()
    fits = unit_fit.fit_pieces(pieces, segments[0], steps=steps, lr=lr, seed=seed, loss=loss)
    seconds = time.perf_counter() - start
    closed = [_closed_form(p) for p in pieces]
    ex = Extraction(demo, ys, segments, fits, closed, seconds, loss)
    check_finite(ex)
    return ex


def check_finite(ex: Extraction) -> None:
    """UsageError when the fit produced NaN or infinite numbers (nothing is written then)."""
    numbers = [ex.total_one_step_mse()]
    for u in ex.units:
        numbers += [*u.r.ravel(), *u.q.ravel(), *u.lam.ravel(), u.one_step_mse, u.rollout_mse]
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
