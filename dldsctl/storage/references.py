"""Reference returns in the store: the scripted expert's average discounted return under a
run's goal protocol (``lfd/expert_return.py``), computed once and kept as JSON under
``<results>/references/<task>/<goals>_length=<T>_gamma=<γ>/seed-<n>.json``.

The protocol decides the variations: ``goals: fixed`` the run's one variation, ``variations``
all 50 of its seed's MT1 set, one episode each (training draws them uniformly).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from dldsctl.env.metaworld import VARIATIONS
from dldsctl.errors import UsageError
from dldsctl.files import read_plain, refuse_link, write_atomic
from dldsctl.training.settings import RunSettings

#: The folder of the store that holds reference returns.
REFERENCES = "references"


def protocol_variations(run: RunSettings) -> list[int]:
    """The goal variations a run trains on."""
    return [run.goal] if run.goal is not None else list(range(VARIATIONS))


def reference_path(results: Path, run: RunSettings) -> Path:
    length, gamma = run.sampling.episode_length, run.ppo.gamma
    protocol = f"{run.sampling.goals}_length={length}_gamma={gamma:g}"
    return results / REFERENCES / run.task / protocol / f"seed-{run.seed}.json"


def reference_return(results: Path, run: RunSettings) -> float:
    """The expert's average discounted return for a run: read from the store, or computed (a
    few seconds) and stored. A cached file that does not hold the same variations and a finite
    return is computed again."""
    path = reference_path(results, run)
    variations = protocol_variations(run)
    for folder in [path, *list(path.parents)[:3]]:  # the file and its folders in the store
        refuse_link(folder)
    try:
        cached = json.loads(read_plain(path, 2**16).decode("utf-8"))
        value = float(cached["discounted_return"])
        if cached["variations"] == variations and math.isfinite(value) and value > 0:
            return value
    except (OSError, ValueError, KeyError, TypeError, UsageError):
        pass
    from dldsctl.lfd.expert_return import expert_return

    length, gamma = run.sampling.episode_length, run.ppo.gamma
    found = expert_return(run.task, run.seed, variations, length, gamma)
    record = {
        "task": run.task,
        "goals": str(run.sampling.goals),
        "seed": run.seed,
        "episode_length": length,
        "gamma": gamma,
        "variations": found.variations,
        "discounted_return": found.discounted_return,
        "success_rate": found.success_rate,
    }
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_atomic(path, (json.dumps(record) + "\n").encode())
    except OSError:
        pass  # a store that cannot be written still gets its numbers, computed each time
    return found.discounted_return
