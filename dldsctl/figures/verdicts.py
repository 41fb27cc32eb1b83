"""The one rule that decides a claim (docs/method.md, "Deciding the paper's claims").

Scores arrive as exact fractions (successful episodes of the episodes counted), so that two
runs with equal counts tie exactly. A comparison is rliable's probability of improvement
P(X > Y) (ties count one half), averaged over tasks, with a 95% stratified-bootstrap
interval (runs resampled within each task and variant); a claim that a variant fails or learns
compares its mean score with ``LEARNT``. Four verdicts:

- **holds**: the interval is clear of "no difference" (P = 0.5, or the threshold) in the
  claimed direction; for ``level``, it lies inside ``LEVEL_MARGIN`` of 0.5;
- **reversed**: it is clear of it the other way (for ``level``: clear of 0.5, one is ahead);
- **not shown**: neither, while at least one compared run learns; ``seeds_needed`` says about
  how many seeds the observed spread would need to decide it;
- **untestable**: no compared run learns within the budget.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

HOLDS, REVERSED, NOT_SHOWN, UNTESTABLE = "holds", "reversed", "not shown", "untestable"
VERDICTS = (HOLDS, REVERSED, NOT_SHOWN, UNTESTABLE)
#: A run learns a task when its final training success is at least this (one successful
#: episode in ten).
LEARNT = Fraction(1, 10)
#: ``level`` holds when P's interval lies within 0.5 ± this.
LEVEL_MARGIN = 0.2
#: Bootstrap resamples of every interval, and the seed of their generator.
RESAMPLES = 2000
BOOTSTRAP_SEED = 0
#: Relations a claim may state: a comparison of its subject with others, or of its subject's
#: score with ``LEARNT``.
COMPARISONS = ("ahead", "behind", "level")
THRESHOLDS = ("fails", "learns")
RELATIONS = COMPARISONS + THRESHOLDS


@dataclass(frozen=True)
class Estimate:
    """A statistic's point value, its 95% interval and the verdict the rule gives it."""

    value: float
    low: float
    high: float
    verdict: str
    #: about how many seeds a cell the observed spread would need to decide it (``not shown``
    #: only; ``math.inf`` when the point estimate is at "no difference" itself)
    seeds_needed: float | None = None


def dense_ranks(groups: list[list[Fraction]]) -> list[np.ndarray]:
    """Each group's scores as integer ranks over all groups' scores: order and exact ties kept,
    so comparisons on the ranks are comparisons of the fractions."""
    order = {v: i for i, v in enumerate(sorted({v for g in groups for v in g}))}
    return [np.array([order[v] for v in g], dtype=np.int64) for g in groups]


def _improvement(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """P(X > Y) + P(X = Y) / 2 over the last two axes' pairs (x: (..., n), y: (..., m))."""
    diff = np.sign(x[..., :, None] - y[..., None, :])
    return (diff.mean(axis=(-2, -1)) + 1.0) / 2.0


def _interval(samples: np.ndarray) -> tuple[float, float]:
    low, high = np.percentile(samples, [2.5, 97.5])
    return float(low), float(high)


def _needed(seeds: int, half_width: float, distance: float) -> float:
    """Seeds for an interval of half width ``half_width`` at ``seeds`` seeds to shrink to
    ``distance`` (the width falls as one over the square root of the seeds)."""
    if distance <= 0:
        return math.inf
    return float(max(seeds + 1, math.ceil(seeds * (half_width / distance) ** 2)))


def improvement(
    tasks: list[tuple[list[Fraction], list[Fraction]]], relation: str, seeds: int
) -> Estimate:
    """P(subject > other) averaged over ``tasks`` (each: the subject's and the other's scores),
    its stratified-bootstrap interval and the verdict of ``relation`` (``COMPARISONS``)."""
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    point, samples = 0.0, np.zeros(RESAMPLES)
    for x_scores, y_scores in tasks:
        x, y = dense_ranks([x_scores, y_scores])
        point += float(_improvement(x, y))
        xs = x[rng.integers(0, len(x), (RESAMPLES, len(x)))]
        ys = y[rng.integers(0, len(y), (RESAMPLES, len(y)))]
        samples += _improvement(xs, ys)
    point, samples = point / len(tasks), samples / len(tasks)
    low, high = _interval(samples)
    half = (high - low) / 2
    if relation == "level":
        if low > 0.5 or high < 0.5:
            return Estimate(point, low, high, REVERSED)
        if low >= 0.5 - LEVEL_MARGIN and high <= 0.5 + LEVEL_MARGIN:
            return Estimate(point, low, high, HOLDS)
        distance = LEVEL_MARGIN - abs(point - 0.5)
        return Estimate(point, low, high, NOT_SHOWN, _needed(seeds, half, distance))
    ahead = relation == "ahead"
    if low > 0.5:
        return Estimate(point, low, high, HOLDS if ahead else REVERSED)
    if high < 0.5:
        return Estimate(point, low, high, REVERSED if ahead else HOLDS)
    return Estimate(point, low, high, NOT_SHOWN, _needed(seeds, half, abs(point - 0.5)))


def against_threshold(scores: list[Fraction], relation: str) -> Estimate:
    """The mean of one variant's scores on one task against ``LEARNT``, with its bootstrap
    interval, and the verdict of ``relation`` (``THRESHOLDS``)."""
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    values = np.array([float(s) for s in scores])
    point = float(values.mean())
    low, high = _interval(values[rng.integers(0, len(values), (RESAMPLES, len(values)))].mean(1))
    fails = relation == "fails"
    if high < LEARNT:
        return Estimate(point, low, high, HOLDS if fails else REVERSED)
    if low >= LEARNT:
        return Estimate(point, low, high, REVERSED if fails else HOLDS)
    half = (high - low) / 2
    return Estimate(
        point, low, high, NOT_SHOWN, _needed(len(values), half, abs(point - float(LEARNT)))
    )


def combine(verdicts: list[str]) -> str:
    """One verdict of several that must all hold (pairs of a comparison, tasks of a threshold
    claim): reversed if any is, holds if every testable one does, untestable if none is
    testable, else not shown."""
    testable = [v for v in verdicts if v != UNTESTABLE]
    if not testable:
        return UNTESTABLE
    if REVERSED in testable:
        return REVERSED
    if all(v == HOLDS for v in testable):
        return HOLDS
    return NOT_SHOWN


def learns(scores: list[Fraction]) -> bool:
    """Whether any of the runs learns (final training success ≥ ``LEARNT``)."""
    return any(s >= LEARNT for s in scores)
