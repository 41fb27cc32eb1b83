"""rliable's stratified bootstrap (Agarwal et al. 2021), on NumPy alone, draw for draw.

rliable builds its intervals on arch's bootstrap classes, which do not import under pandas 3;
dldsctl computes the same numbers here, so that it installs beside any pandas ≥ 2. Each
resample draws, from NumPy's global generator, one run index per (run, task) cell of each
score matrix (``np.random.choice(runs, shape)``: runs are resampled within each task, the
tasks are kept), applies the statistic, and the 95% interval is the 2.5th and 97.5th
``np.percentile`` of the resampled statistics: rliable's ``get_interval_estimates`` and
``create_performance_profile`` with their defaults (percentile method, no task bootstrap).
tests/test_estimators.py holds them to numbers rliable computed (tests/data/rliable_reference.json).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import numpy as np

#: The interval's coverage, and its tails as arch computes them from it.
COVERAGE = 0.95
_ALPHA = (1.0 - COVERAGE) / 2
PERCENTILES = [100 * _ALPHA, 100 * (1.0 - _ALPHA)]

Scores = np.ndarray | Sequence[np.ndarray]


def _cells(shape: tuple[int, ...]) -> list[np.ndarray]:
    """The index of every axis but the first (the tasks, ...), shaped to broadcast."""
    return list(np.ogrid[tuple(slice(n) for n in (0, *shape[1:]))][1:])


def _resample(scores: np.ndarray, cells: list[np.ndarray]) -> np.ndarray:
    """One stratified resample: every cell takes a run drawn with replacement in its task."""
    runs = np.random.choice(scores.shape[0], scores.shape, replace=True)
    return scores[(runs, *cells)]


def _arrays(scores: Scores) -> list[np.ndarray]:
    """One (runs × tasks) matrix, or several (a comparison's), as a list."""
    return [scores] if isinstance(scores, np.ndarray) else list(scores)


def resampled_statistics(
    arrays: list[np.ndarray], statistic: Callable[..., np.ndarray], reps: int, width: int
) -> np.ndarray:
    """``statistic`` (``width`` numbers) of ``reps`` stratified resamples (rows) of the
    matrices ``arrays``, each resampled on its own in turn."""
    cells = [_cells(a.shape) for a in arrays]
    results = np.zeros((reps, width))
    for r in range(reps):
        results[r] = statistic(*(_resample(a, c) for a, c in zip(arrays, cells, strict=True)))
    return results


def percentile_interval(results: np.ndarray) -> np.ndarray:
    """The 95% percentile interval of each column: row 0 the lower, row 1 the upper bounds."""
    lower = np.zeros(results.shape[1])
    upper = np.zeros(results.shape[1])
    for i in range(results.shape[1]):
        lower[i], upper[i] = np.percentile(results[:, i], PERCENTILES)
    return np.vstack((lower, upper))


def interval_estimates(
    score_dict: Mapping[str, Scores], statistic: Callable[..., np.ndarray], reps: int
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Point estimate and 95% stratified-bootstrap interval of ``statistic`` per key, the keys
    resampled in order from one stream (rliable's ``get_interval_estimates``)."""
    points, intervals = {}, {}
    for key, scores in score_dict.items():
        arrays = _arrays(scores)
        point = points[key] = statistic(*arrays)
        width = 1 if np.isscalar(point) else point.shape[0]
        intervals[key] = percentile_interval(resampled_statistics(arrays, statistic, reps, width))
    return points, intervals


def performance_profiles(
    score_dict: Mapping[str, np.ndarray],
    taus: np.ndarray,
    profile: Callable[[np.ndarray, np.ndarray], np.ndarray],
    reps: int,
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """``profile(scores, taus)`` per key with its 95% intervals at every τ (rliable's
    ``create_performance_profile`` with a custom profile function)."""
    return interval_estimates(score_dict, lambda scores: profile(scores, taus), reps)
