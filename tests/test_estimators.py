"""The fast estimators give rliable's numbers to the bit, in the bootstrap as well."""

from __future__ import annotations

import numpy as np
import pytest
from rliable import library as rly
from rliable import metrics

from dldsctl.figures import estimators
from dldsctl.figures.statistics import REPS, TAUS, global_numpy_seed


def _score_sets() -> list[np.ndarray]:
    rng = np.random.default_rng(7)
    return [
        rng.random((runs, tasks))
        for runs, tasks in ((1, 1), (3, 1), (3, 4), (5, 2), (10, 7), (4, 3))
    ] + [
        rng.integers(0, 4, (6, 3)) / 3.0,  # counts: many ties
        np.full((3, 2), 0.5),
        np.array([[139 / 150, 1.0], [139 / 150, 0.0]]),
    ]


@pytest.mark.parametrize("scores", _score_sets())
def test_each_estimator_equals_rliables(scores):
    assert estimators.iqm(scores) == metrics.aggregate_iqm(scores)
    assert estimators.mean(scores) == metrics.aggregate_mean(scores)
    assert estimators.optimality_gap(scores) == metrics.aggregate_optimality_gap(scores)
    other = np.roll(scores, 1, axis=0) * 0.9 + 0.05
    for x, y in ((scores, other), (other, scores), (scores, scores), (scores, scores[:1])):
        assert estimators.probability_of_improvement(x, y) == (
            metrics.probability_of_improvement(x, y)
        )
    assert np.array_equal(
        estimators.score_distribution(scores, TAUS), rly.score_distributions(scores, TAUS)
    )


def test_the_bootstrap_intervals_are_rliables():
    scores = {"a": _score_sets()[4], "b": _score_sets()[4][::-1] * 0.8}
    for fast, slow in (
        (estimators.iqm, metrics.aggregate_iqm),
        (estimators.optimality_gap, metrics.aggregate_optimality_gap),
    ):
        with global_numpy_seed(0):
            ours = rly.get_interval_estimates(scores, fast, reps=REPS)
        with global_numpy_seed(0):
            theirs = rly.get_interval_estimates(scores, slow, reps=REPS)
        for key in scores:
            assert ours[0][key] == theirs[0][key]
            assert np.array_equal(ours[1][key], theirs[1][key])
    with global_numpy_seed(0):
        ours = rly.create_performance_profile(
            scores, TAUS, custom_profile_func=estimators.score_distribution, reps=200
        )
    with global_numpy_seed(0):
        theirs = rly.create_performance_profile(scores, TAUS, reps=200)
    for key in scores:
        assert np.array_equal(ours[0][key], theirs[0][key])
        assert np.array_equal(ours[1][key], theirs[1][key])
