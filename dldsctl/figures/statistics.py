"""The field's statistics over a figure's runs, as rliable computes them (Agarwal et al.
2021): per task the final success's mean and IQM, across tasks the aggregate IQM and
optimality gap, the probability that one variant improves on another (all with 95%
stratified-bootstrap CIs), and performance profiles.

"Final" has three readings, all reported: ``train``, the training success rate of the last
``TRAIN_TAIL`` iterations (what the paper's fig. 2 plots); ``eval``, the run's last
deterministic evaluation; ``return``, the normalised return (average discounted return over
the scripted expert's) of the last ``TRAIN_TAIL`` iterations, whose performance profile is
the paper's thresholded success (its Fig. 7 caption) at every threshold τ at once.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path

import numpy as np
import pandas as pd

from dldsctl.errors import UsageError
from dldsctl.figures import aggregate as res
from dldsctl.figures import bootstrap, estimators
from dldsctl.storage import store

#: Iterations whose training success rates make a run's final training success (150 episodes
#: at the default schedule of 50 episodes an iteration).
TRAIN_TAIL = 3
#: Bootstrap resamples of every interval (rliable's default is 50,000; 2,000 keep a figure of
#: 105 runs within seconds, and the intervals move in the third digit).
REPS = 2000
#: The three readings of "final".
MEASURES = ("train", "eval", "return")
#: How the tables and plots name them.
MEASURE_LABELS = {
    "train": "final training success",
    "eval": "last evaluation success",
    "return": "normalised return (the paper's thresholded measure)",
}
#: Thresholds τ of the performance profiles.
TAUS = np.linspace(0.0, 1.0, 41)


def final_scores(frame: pd.DataFrame) -> dict[str, float]:
    """A finished run's final training success (mean of the last ``TRAIN_TAIL`` iterations)
    and its last deterministic evaluation (absent when it never evaluated). The training
    success is its successful episodes of the episodes counted, so equal counts tie."""
    successes, episodes = res.success_counts(frame)
    out = {
        "train": float(
            Fraction(int(successes[-TRAIN_TAIL:].sum()), int(episodes[-TRAIN_TAIL:].sum()))
        )
    }
    evaluated = frame["eval_success_rate"].dropna()
    if len(evaluated):
        out["eval"] = float(evaluated.iloc[-1])
    if res.NORMALISED_RETURN in frame:
        out["return"] = float(frame[res.NORMALISED_RETURN].tail(TRAIN_TAIL).mean())
    return out


@dataclass
class ScoreSet:
    """Final scores of a figure's finished runs: ``scores[measure][variant]`` is a (runs,
    tasks) matrix over ``tasks``, the same number of runs in every cell (what the statistics
    across tasks resample); ``by_task[measure][variant][task]`` holds every finished run of
    the cell (where a task has more seeds than another, the per-task statistics use them
    all); ``notes`` says what was left out of which."""

    tasks: list[str]
    variants: list[str]
    scores: dict[str, dict[str, np.ndarray]]
    runs: int
    notes: list[str] = field(default_factory=list)
    by_task: dict[str, dict[str, dict[str, np.ndarray]]] = field(default_factory=dict)

    @property
    def most_runs(self) -> int:
        """The most finished runs of any cell (``runs`` where every cell has the same)."""
        cells = [c for by_variant in self.by_task.values() for c in by_variant.values()]
        return max((len(runs) for c in cells for runs in c.values()), default=self.runs)

    def task_scores(self, measure: str, variant: str, task: str) -> np.ndarray:
        """Every finished run's score of one cell, (runs,)."""
        return self.by_task[measure][variant][task]


def score_set(
    cells: dict[tuple[str, str], list[dict[str, float]]],
    tasks,
    variants,
    expected: dict[str, int] | None = None,
) -> ScoreSet:
    """``cells[(task, variant)]``: the final scores of that cell's finished runs, in seed order.

    rliable's stratified bootstrap resamples runs per task, so every cell must give the same
    number of runs r: tasks with a cell short of its seeds are left out (a figure still being
    run), the seeds being ``expected[task]`` or, without it, the most that any cell has; when no
    task would stay, every task with runs. r is the fewest of any kept cell.
    """
    notes = []
    complete = [t for t in tasks if all(cells.get((t, v)) for v in variants)]
    if not complete:
        raise UsageError("no task where every variant has a finished run; nothing to aggregate")
    most = max(len(cells[(t, v)]) for t in complete for v in variants)
    wanted = {t: (expected or {}).get(t, most) for t in complete}
    kept = [t for t in complete if all(len(cells[(t, v)]) >= wanted[t] for v in variants)]
    if not kept:
        kept = complete
    for t in tasks:
        if t not in kept:
            reason = "a variant has no finished run" if t not in complete else "runs unfinished"
            notes.append(f"{t}: left out of the aggregate ({reason})")
    runs = min(len(cells[(t, v)]) for t in kept for v in variants)
    for t in kept:
        for v in variants:
            extra = len(cells[(t, v)]) - runs
            if extra:
                notes.append(
                    f"{t} / {v}: {extra} run(s) beyond the {runs} of every cell are in the "
                    "per-task statistics, not in those across tasks"
                )
    scores: dict[str, dict[str, np.ndarray]] = {m: {} for m in MEASURES}
    by_task: dict[str, dict[str, dict[str, np.ndarray]]] = {m: {} for m in MEASURES}
    for m in MEASURES:
        for v in variants:
            every = {t: np.array([run.get(m, np.nan) for run in cells[(t, v)]]) for t in kept}
            matrix = np.array([every[t][:runs] for t in kept], dtype=float).T  # (runs, tasks)
            if np.isnan(matrix).any():
                notes.append(f"{m}: {v} has runs without an evaluation; {m} left out for it")
                continue
            scores[m][v] = matrix
            by_task[m][v] = {
                t: every[t] if not np.isnan(every[t]).any() else matrix[:, j]
                for j, t in enumerate(kept)
            }
    return ScoreSet(kept, list(variants), scores, runs, notes, by_task)


@contextmanager
def global_numpy_seed(seed: int) -> Iterator[None]:
    """NumPy's global generator seeded with ``seed`` inside, restored after: rliable's
    stratified bootstrap draws its resamples from it (``np.random.choice``), so this is what
    makes its intervals reproducible (a ``random_state`` argument, deprecated there, is not
    used by its resampling: the intervals are the same bit for bit without it)."""
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(state)


def interval(
    score_dict: dict[str, np.ndarray], func, seed: int = 0, reps: int = REPS
) -> dict[str, tuple]:
    """rliable's point estimate and 95% stratified-bootstrap interval (``reps`` resamples) of
    ``func`` per key."""
    with global_numpy_seed(seed):
        points, cis = bootstrap.interval_estimates(score_dict, func, reps)
    return {k: (np.atleast_1d(points[k]), cis[k]) for k in score_dict}


def per_task(scores: ScoreSet, measure: str, reps: int = REPS) -> list[dict]:
    """Per task and variant: mean and IQM of the final scores with 95% bootstrap CIs, over
    every finished run of the cell."""
    rows = []
    for task in scores.tasks:
        single = {v: scores.task_scores(measure, v, task)[:, None] for v in scores.scores[measure]}
        if not single:
            continue
        both = interval(
            single, lambda x: np.array([estimators.mean(x), estimators.iqm(x)]), reps=reps
        )
        for v, (point, ci) in both.items():
            rows.append(_row("task", measure, task, v, "mean", (point[:1], ci[:, :1])))
            rows.append(_row("task", measure, task, v, "iqm", (point[1:], ci[:, 1:])))
    return rows


def across_tasks(scores: ScoreSet, measure: str, reps: int = REPS) -> list[dict]:
    """Per variant over all tasks: the aggregate IQM and optimality gap with 95% CIs."""
    found = scores.scores[measure]
    if not found:
        return []
    both = interval(
        found,
        lambda x: np.array([estimators.iqm(x), estimators.optimality_gap(x)]),
        reps=reps,
    )
    rows = []
    for v, (point, ci) in both.items():
        rows.append(_row("aggregate", measure, "all", v, "iqm", (point[:1], ci[:, :1])))
        rows.append(_row("aggregate", measure, "all", v, "optimality_gap", (point[1:], ci[:, 1:])))
    return rows


def improvement(scores: ScoreSet, measure: str, reference: str, reps: int = REPS) -> list[dict]:
    """P(reference > baseline) over tasks with 95% CIs, for every other variant."""
    found = scores.scores[measure]
    if reference not in found:
        return []
    pairs = {v: (found[reference], found[v]) for v in found if v != reference}
    if not pairs:
        return []
    est = interval(pairs, estimators.probability_of_improvement, reps=reps)
    return [_row("improvement", measure, "all", v, f"P({reference} > it)", est[v]) for v in pairs]


def _row(kind: str, measure: str, task: str, variant: str, statistic: str, estimate) -> dict:
    point, ci = estimate
    return {
        "kind": kind,
        "measure": measure,
        "task": task,
        "variant": variant,
        "statistic": statistic,
        "value": float(np.ravel(point)[0]),
        "low": float(np.ravel(ci[0])[0]),
        "high": float(np.ravel(ci[1])[0]),
    }


def profiles(scores: ScoreSet, measure: str, reps: int = REPS) -> tuple[dict, dict]:
    """rliable's performance profiles (fraction of runs with final score > τ, τ in ``TAUS``)
    with 95% CIs (``global_numpy_seed``)."""
    with global_numpy_seed(0):
        return bootstrap.performance_profiles(
            scores.scores[measure], TAUS, estimators.score_distribution, reps
        )


def load_cells(runs, variants_of) -> dict[tuple[str, str], list[dict[str, float]]]:
    """Final scores of every finished run, grouped by (task, variant label)."""
    cells: dict[tuple[str, str], list[dict[str, float]]] = {}
    for r in runs:
        frame = res.load_metrics(r.directory, res.NORMALISED_RETURN)
        if frame is None or store.run_state(r.directory) != "done":
            continue
        cells.setdefault((r.address.task, variants_of(r)), []).append(final_scores(frame))
    return cells


def write_profile_plot(
    scores: ScoreSet, stem: Path, title: str, reps: int = REPS
) -> tuple[list[Path], list[list]]:
    """The performance profiles of both measures side by side (PNG, PDF); returns the paths and
    the CSV rows (measure, variant, tau, fraction, low, high)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dldsctl.figures.plots import save_png_pdf

    fig, axes = plt.subplots(1, len(MEASURES), figsize=(16, 4.2), sharey=True)
    rows = []
    colors = plt.get_cmap("tab10")
    for ax, measure in zip(axes, MEASURES, strict=True):
        if not scores.scores[measure]:
            ax.set_title(f"{measure}: no runs")
            continue
        points, cis = profiles(scores, measure, reps)
        for i, v in enumerate(scores.variants):
            if v not in points:
                continue
            ax.plot(TAUS, points[v], color=colors(i % 10), label=v)
            ax.fill_between(TAUS, cis[v][0], cis[v][1], color=colors(i % 10), alpha=0.15)
            rows += [
                [measure, v, float(t), float(p), float(lo), float(hi)]
                for t, p, lo, hi in zip(TAUS, points[v], cis[v][0], cis[v][1], strict=True)
            ]
        ax.set_title(
            f"{MEASURE_LABELS[measure]}\n({len(scores.tasks)} tasks × {scores.runs} runs)",
            fontsize=9,
        )
        ax.set_xlabel("τ")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("fraction of runs with final score > τ")
    axes[0].legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    return save_png_pdf(fig, stem, dpi=120), rows


@dataclass(frozen=True)
class ThresholdVerdict:
    """The reference against one variant at every threshold τ of a performance profile:
    how many thresholds it is ahead at, behind at and level at (its profile above, below or
    equal to the other's, point estimates), and the τ where the sign of the difference flips."""

    variant: str
    ahead: int
    behind: int
    level: int
    flips: list[float]


def threshold_verdicts(points: dict[str, np.ndarray], reference: str) -> list[ThresholdVerdict]:
    """``points``: each variant's profile over ``TAUS``; one verdict per other variant."""
    out = []
    for v, profile in points.items():
        if v == reference:
            continue
        sign = np.sign(np.round(points[reference] - profile, 12))
        nonzero = [(t, s) for t, s in zip(TAUS, sign, strict=True) if s]
        flips = [float(t) for (_, a), (t, b) in zip(nonzero, nonzero[1:], strict=False) if a != b]
        out.append(
            ThresholdVerdict(
                v, int((sign > 0).sum()), int((sign < 0).sum()), int((sign == 0).sum()), flips
            )
        )
    return out
