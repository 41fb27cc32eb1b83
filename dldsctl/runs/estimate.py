"""What runs still cost: env steps to do and wall time, from the rates of finished runs.

A finished run's metrics.csv ends with its cumulative ``wall_time_s`` at its last env step, so
its seconds per env step include everything a run does (env, inference, update, evaluation)
under the load it ran with. A run still to do takes the median rate of finished runs that ran
the same algorithm on the same task with the same engine (``compile`` and ``env``), else the
same algorithm and engine on any task, else the same algorithm; a run with none of these is
left out of the time and counted.
"""

from __future__ import annotations

import heapq
import statistics
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dldsctl.errors import UsageError
from dldsctl.storage import config_file, metrics_file, store
from dldsctl.training.settings import RunSettings

#: Seconds to start a run's process (Python, torch, Metaworld imports) and build its envs.
START_S = 3.0


@dataclass
class Cost:
    """The work left in a list of runs."""

    runs: int  # runs still to do (missing, partial or failed)
    partial: int  # of which resume from a checkpoint
    env_steps: int  # env steps still to run
    seconds: float  # wall time with ``jobs`` processes (runs without a rate left out)
    jobs: int
    unknown: int  # runs with no finished run to take a rate from
    by_other_task: int  # runs whose rate comes from the same algorithm on other tasks
    finished_runs: int  # finished runs of the store that gave rates
    stale: int = 0  # of the runs to do, those stored with other keys (refused until moved away)


Key = tuple[str, str, bool, str]  # task, algo, compile, env


def _rate_key(run: RunSettings) -> Key:
    return run.task, run.policy.algo, run.execution.compile, run.execution.env


def finished_rates(results: Path) -> dict[Key, list[float]]:
    """Seconds per env step of every finished run under ``results``, by (task, algo, compile,
    env)."""
    rates: dict[Key, list[float]] = {}
    for done in results.glob("*/*/*/seed-*/done"):
        directory = done.parent
        try:
            run = RunSettings.of(config_file.read_config(directory))
            last = metrics_file.read_metrics_rows(directory)[-1]
            rate = float(last["wall_time_s"]) / float(last["env_steps"])
        except (UsageError, IndexError, KeyError, TypeError, ValueError, ZeroDivisionError):
            continue  # an unreadable config (StoreError), a plugin no longer installed, …
        rates.setdefault(_rate_key(run), []).append(rate)
    return rates


def _steps_done(directory: Path) -> int:
    rows = metrics_file.read_metrics_rows(directory)
    return int(rows[-1]["env_steps"]) if rows else 0


def makespan(durations: list[float], jobs: int) -> float:
    """Wall time of ``durations`` on ``jobs`` workers, longest first to the least loaded."""
    loads = [0.0] * max(1, jobs)
    for d in sorted(durations, reverse=True):
        heapq.heapreplace(loads, loads[0] + d)
    return max(loads)


def cost(runs: list[tuple[dict[str, Any], Path]], results: Path, jobs: int) -> Cost:
    """The cost of the runs of ``runs`` that are not done, with ``jobs`` processes."""
    rates = finished_rates(results)
    by_engine: dict[tuple[str, bool, str], list[float]] = {}
    by_name: dict[str, list[float]] = {}
    for (_, algo, compiled, env), values in rates.items():
        by_engine.setdefault((algo, compiled, env), []).extend(values)
        by_name.setdefault(algo, []).extend(values)
    durations: list[float] = []
    todo = partial = steps = unknown = other = stale_runs = 0
    for cfg, directory in runs:
        state = store.planned_state(directory, cfg)
        stale = state == "stale"
        if state in ("done", "running"):
            continue
        todo += 1
        stale_runs += stale
        done_steps = _steps_done(directory) if state != "missing" and not stale else 0
        partial += done_steps > 0
        run = RunSettings.of(cfg)
        left = max(0, run.total_steps - done_steps)
        steps += left
        key = _rate_key(run)
        _, algo, compiled, env = key
        known = rates.get(key)
        other_tasks = by_engine.get((algo, compiled, env)) or by_name.get(algo)
        chosen = known or other_tasks
        if not chosen:
            unknown += 1
            continue
        other += not known
        durations.append(START_S + left * statistics.median(chosen))
    return Cost(
        runs=todo,
        partial=partial,
        env_steps=steps,
        seconds=makespan(durations, jobs) if durations else 0.0,
        jobs=jobs,
        unknown=unknown,
        by_other_task=other,
        finished_runs=sum(len(v) for v in rates.values()),
        stale=stale_runs,
    )


#: Iterations from which the compiled update pays for its one-off compile on a cold cache
#: (docs/performance.md: ~25 iterations cold, ~5 warm).
COMPILE_PAYS_AFTER = 25


def compile_advice(cfgs: list[dict[str, Any]]) -> str:
    """One line where eager runs still to do are long enough for ``compile=true`` to pay for
    its compile (a k-step policy's update about four times as fast); "" otherwise."""
    runs = [RunSettings.of(c) for c in cfgs]
    long_eager = [
        r for r in runs if not r.execution.compile and r.schedule.iterations >= COMPILE_PAYS_AFTER
    ]
    if not long_eager:
        return ""
    if len(runs) == 1:
        which = "this run is"
    else:
        which = f"{len(long_eager)} of these runs " + ("is" if len(long_eager) == 1 else "are")
    return (
        f"{which} eager and {COMPILE_PAYS_AFTER} iterations or "
        "longer: --set compile=true (a C++ compiler needed) makes a k-step policy's update "
        "about 4 times as fast once compiled, which pays for the compile after ~5 iterations "
        "(~25 on a cold cache); a variant of its own (other float rounding), so a profile "
        "sets it in its overrides for all its runs, as paper-setting does (docs/performance.md)"
    )


def describe(c: Cost) -> str:
    """One line: what is left and how long it takes."""
    if not c.runs:
        return "nothing to run: every run is done (or running)"
    hours, rest = divmod(int(round(c.seconds)), 3600)
    span = f"{hours} h {rest // 60:02d} min" if hours else f"{rest // 60} min {rest % 60:02d} s"
    line = (
        f"to run: {c.runs} runs ({c.partial} resuming), {c.env_steps:,} env steps; "
        f"about {span} with --jobs {c.jobs}, from the rates of {c.finished_runs} finished runs"
    )
    if c.by_other_task:
        line += f" ({c.by_other_task} runs by the same algorithm's rate on other tasks)"
    if c.unknown:
        line += f"; {c.unknown} runs have no finished run of their algorithm and are not timed"
    if c.stale:
        line += (
            f"; {c.stale} of them are stale (stored with other keys): they are refused until "
            "moved away, or made under another --results"
        )
    return line
