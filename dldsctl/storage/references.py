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
from typing import Any

from dldsctl.env.metaworld import VARIATIONS, fixed_goal
from dldsctl.errors import UsageError
from dldsctl.files import read_plain, refuse_link, write_atomic

#: The folder of the store that holds reference returns.
REFERENCES = "references"


def protocol_variations(cfg: dict[str, Any]) -> list[int]:
    """The goal variations a run of ``cfg`` trains on."""
    if cfg["goals"] == "fixed":
        return [fixed_goal(cfg["seed"])]
    return list(range(VARIATIONS))


def reference_path(results: Path, cfg: dict[str, Any]) -> Path:
    protocol = f"{cfg['goals']}_length={cfg['episode_length']}_gamma={cfg['gamma']:g}"
    return results / REFERENCES / cfg["task"] / protocol / f"seed-{cfg['seed']}.json"


def reference_return(results: Path, cfg: dict[str, Any]) -> float:
    """The expert's average discounted return for a run of ``cfg``: read from the store, or
    computed (a few seconds) and stored. A cached file that does not hold the same variations
    and a finite return is computed again."""
    path = reference_path(results, cfg)
    variations = protocol_variations(cfg)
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

    found = expert_return(cfg["task"], cfg["seed"], variations, cfg["episode_length"], cfg["gamma"])
    record = {
        "task": cfg["task"],
        "goals": cfg["goals"],
        "seed": cfg["seed"],
        "episode_length": cfg["episode_length"],
        "gamma": cfg["gamma"],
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
