"""dldsctl's estimators and stratified bootstrap give rliable's numbers to the bit.

rliable is not installed beside dldsctl (it holds pandas below 3); its numbers on these score
sets are in data/rliable_reference.json, made with rliable by data/make_rliable_reference.py.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path

import numpy as np
import pytest

from dldsctl.figures import bootstrap, estimators
from dldsctl.figures.statistics import REPS, TAUS, global_numpy_seed, interval

REFERENCE_FILE = Path(__file__).parent / "data" / "rliable_reference.json"

__all__ = ["BOOTSTRAP_SETS", "PAIRS", "REPS", "TAUS", "score_sets"]


def score_sets() -> list[np.ndarray]:
    rng = np.random.default_rng(7)
    return [
        rng.random((runs, tasks))
        for runs, tasks in ((1, 1), (3, 1), (3, 4), (5, 2), (10, 7), (4, 3))
    ] + [
        rng.integers(0, 4, (6, 3)) / 3.0,  # counts: many ties
        np.full((3, 2), 0.5),
        np.array([[139 / 150, 1.0], [139 / 150, 0.0]]),
        np.array([[0.5, np.nan], [0.25, 1.0]]),  # a NaN: SciPy's own handling
    ]


def BOOTSTRAP_SETS() -> dict[str, np.ndarray]:  # noqa: N802 (a constant, built fresh)
    ten = score_sets()[4]
    return {"a": ten, "b": ten[::-1] * 0.8, "counts": np.round(ten * 50) / 50}


def PAIRS() -> dict[str, tuple[np.ndarray, np.ndarray]]:  # noqa: N802
    """Comparisons, each matrix resampled on its own, of equal and of different run counts."""
    ten = score_sets()[4]
    return {"reversed": (ten, ten[::-1] * 0.8), "fewer": (ten, np.round(ten[:4] * 50) / 50)}


@functools.cache
def reference() -> dict:
    return json.loads(REFERENCE_FILE.read_text())


def _same(ours, theirs) -> bool:
    return np.array_equal(np.asarray(ours, dtype=float), np.asarray(theirs), equal_nan=True)


@pytest.mark.parametrize("index", range(len(score_sets())))
def test_each_estimator_equals_rliables(index):
    scores, want = score_sets()[index], reference()["estimators"][index]
    assert _same(estimators.iqm(scores), want["iqm"])
    assert _same(estimators.mean(scores), want["mean"])
    assert _same(estimators.optimality_gap(scores), want["optimality_gap"])
    other = np.roll(scores, 1, axis=0) * 0.9 + 0.05
    pairs = ((scores, other), (other, scores), (scores, scores), (scores, scores[:1]))
    got = [estimators.probability_of_improvement(x, y) for x, y in pairs]
    assert _same(got, want["improvement"])
    assert _same(estimators.score_distribution(scores, TAUS), want["score_distribution"])


def test_the_bootstrap_intervals_are_rliables():
    """Point estimates and 95% intervals of one and two statistics, a comparison of two
    independently resampled matrices, and the performance profiles at every τ."""
    sets = BOOTSTRAP_SETS()
    want = reference()["intervals"]

    def both(x):
        return np.array([estimators.iqm(x), estimators.optimality_gap(x)])

    for name, func in (("iqm_and_gap", both), ("mean", estimators.mean)):
        with global_numpy_seed(0):
            points, cis = bootstrap.interval_estimates(sets, func, REPS)
        for key in sets:
            assert _same(points[key], want[name][key]["point"]), (name, key)
            assert _same(cis[key], want[name][key]["ci"]), (name, key)
    with global_numpy_seed(3):
        points, cis = bootstrap.interval_estimates(
            PAIRS(), estimators.probability_of_improvement, REPS
        )
    for key in PAIRS():
        assert _same(points[key], want["improvement"][key]["point"]), key
        assert _same(cis[key], want["improvement"][key]["ci"]), key
    with global_numpy_seed(0):
        points, cis = bootstrap.performance_profiles(
            sets, TAUS, estimators.score_distribution, REPS // 10
        )
    for key in sets:
        assert _same(points[key], want["profile"][key]["point"]), key
        assert _same(cis[key], want["profile"][key]["ci"]), key


def test_an_interval_is_reproducible_and_leaves_numpys_generator_as_it_was():
    sets = BOOTSTRAP_SETS()
    np.random.seed(11)
    before = np.random.get_state()[1].copy()
    first = interval(sets, estimators.iqm, reps=300)
    assert np.array_equal(np.random.get_state()[1], before)
    again = interval(sets, estimators.iqm, reps=300)
    other_seed = interval(sets, estimators.iqm, seed=1, reps=300)
    for key in sets:
        assert np.array_equal(first[key][1], again[key][1])
        low, high = first[key][1]
        assert low[0] <= first[key][0][0] <= high[0]
    assert any(not np.array_equal(first[k][1], other_seed[k][1]) for k in sets)


def test_one_run_or_equal_runs_give_an_interval_of_one_point():
    """A cell of one seed, or seeds that agree, cannot be resampled into anything else."""
    one = {"one": np.array([[0.3, 0.9]]), "equal": np.full((4, 2), 0.6)}
    points, cis = bootstrap.interval_estimates(one, estimators.iqm, 200)
    for key in one:
        assert cis[key][0][0] == cis[key][1][0] == points[key]
