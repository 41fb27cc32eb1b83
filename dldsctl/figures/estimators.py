"""rliable's estimators, computed to the same bit without SciPy's per-call machinery.

rliable's stratified bootstrap calls its estimator once per resample (2,000 times an interval).
Its IQM is ``scipy.stats.trim_mean``, its probability of improvement ``scipy.stats.mannwhitneyu``
and its performance profile an ``np.vectorize`` over the thresholds; SciPy's argument and NaN
handling around them costs about a millisecond a call, far more than the arithmetic on a few
dozen scores, so a figure's aggregate table took tens of seconds. These are the same
operations on the same arrays (``tests/test_estimators.py`` holds each to rliable's own
result, ties and one-run cells included):

- ``iqm``: trim_mean's partition at the 25% cuts and the mean of what lies between;
- ``probability_of_improvement``: per task the Mann-Whitney U of x over y (pairs with x > y,
  ties counting one half: the rank sum's value, a half-integer, exact in floats) over
  n_x · n_y, 0.5 for equal score lists, averaged over the tasks;
- ``score_distribution``: per threshold τ the fraction of scores above τ (a count over n).
"""

from __future__ import annotations

import numpy as np


def iqm(scores: np.ndarray) -> float:
    """The interquartile mean of all scores (rliable's ``aggregate_iqm``)."""
    a = np.asarray(scores).ravel()
    if a.size == 0 or np.isnan(a).any():  # SciPy's own NaN and empty handling, as rliable's
        from scipy import stats

        return stats.trim_mean(scores, proportiontocut=0.25, axis=None)
    low = int(0.25 * a.size)
    high = a.size - low
    trimmed = np.partition(a, (low, high - 1))[low:high]
    return np.mean(trimmed.astype(np.result_type(trimmed.dtype, np.float64)), axis=0)


def mean(scores: np.ndarray) -> float:
    """The mean of the per-task means (rliable's ``aggregate_mean``)."""
    return np.mean(np.mean(scores, axis=0, keepdims=False), axis=0)


def optimality_gap(scores: np.ndarray, gamma: float = 1.0) -> float:
    """γ minus the mean of the scores clipped at γ (rliable's ``aggregate_optimality_gap``)."""
    return gamma - np.mean(np.minimum(scores, gamma))


def probability_of_improvement(x: np.ndarray, y: np.ndarray) -> float:
    """P(X > Y) averaged over the tasks (the columns), ties counting one half (rliable's
    ``probability_of_improvement``)."""
    tasks = []
    for task in range(x.shape[1]):
        a, b = x[:, task], y[:, task]
        if np.array_equal(a, b):
            tasks.append(0.5)
            continue
        if np.isnan(a).any() or np.isnan(b).any():  # SciPy's U propagates a NaN
            tasks.append(np.nan)
            continue
        greater = np.count_nonzero(a[:, None] > b[None, :])
        ties = np.count_nonzero(a[:, None] == b[None, :])
        tasks.append((greater + 0.5 * ties) / (len(a) * len(b)))
    return np.mean(tasks)


def score_distribution(scores: np.ndarray, taus: np.ndarray) -> np.ndarray:
    """The fraction of all scores above each τ of ``taus`` (rliable's score distributions)."""
    above = np.asarray(scores).reshape(-1, 1) > np.asarray(taus).reshape(1, -1)
    return np.mean(above, axis=0)
