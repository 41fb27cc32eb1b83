"""Writes rliable_reference.json: rliable's own numbers on the score sets of
tests/test_estimators.py, which dldsctl's estimators and bootstrap must equal to the bit.

rliable is not a dependency of dldsctl (its bootstrap, arch 7, does not import under pandas 3);
to make the file again: ``pip install rliable 'pandas<3'`` in a virtualenv of its own, then
``python tests/data/make_rliable_reference.py``.
"""

from __future__ import annotations

import importlib.metadata
import json
import sys
from pathlib import Path

import numpy as np
from rliable import library as rly
from rliable import metrics

sys.path.insert(0, str(Path(__file__).parents[1]))
from test_estimators import BOOTSTRAP_SETS, PAIRS, REPS, TAUS, score_sets  # noqa: E402

from dldsctl.figures.statistics import global_numpy_seed  # noqa: E402


def _list(value) -> list:
    return np.asarray(value, dtype=float).tolist()


def estimators() -> list[dict]:
    out = []
    for scores in score_sets():
        other = np.roll(scores, 1, axis=0) * 0.9 + 0.05
        pairs = ((scores, other), (other, scores), (scores, scores), (scores, scores[:1]))
        out.append(
            {
                "iqm": float(metrics.aggregate_iqm(scores)),
                "mean": float(metrics.aggregate_mean(scores)),
                "optimality_gap": float(metrics.aggregate_optimality_gap(scores)),
                "improvement": [float(metrics.probability_of_improvement(x, y)) for x, y in pairs],
                "score_distribution": _list(rly.score_distributions(scores, TAUS)),
            }
        )
    return out


def intervals() -> dict:
    sets = BOOTSTRAP_SETS()
    out = {}

    def both(x):
        return np.array([metrics.aggregate_iqm(x), metrics.aggregate_optimality_gap(x)])

    for name, func in (
        ("iqm_and_gap", both),
        ("mean", metrics.aggregate_mean),
    ):
        with global_numpy_seed(0):
            points, cis = rly.get_interval_estimates(sets, func, reps=REPS)
        out[name] = {k: {"point": _list(points[k]), "ci": _list(cis[k])} for k in sets}
    with global_numpy_seed(3):
        points, cis = rly.get_interval_estimates(
            PAIRS(), metrics.probability_of_improvement, reps=REPS
        )
    out["improvement"] = {k: {"point": _list(points[k]), "ci": _list(cis[k])} for k in points}
    with global_numpy_seed(0):
        points, cis = rly.create_performance_profile(sets, TAUS, reps=REPS // 10)
    out["profile"] = {k: {"point": _list(points[k]), "ci": _list(cis[k])} for k in sets}
    return out


if __name__ == "__main__":
    versions = {p: importlib.metadata.version(p) for p in ("rliable", "arch", "numpy", "scipy")}
    reference = {"made_with": versions, "estimators": estimators(), "intervals": intervals()}
    target = Path(__file__).with_name("rliable_reference.json")
    target.write_text(json.dumps(reference, indent=1) + "\n")
    print(f"wrote {target}")
