"""Loading the run store into pandas and aggregating over seeds (mean, bootstrap CI, IQM)."""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from dldsctl.errors import UsageError
from dldsctl.files import read_plain
from dldsctl.storage import config_file, metrics_row, store
from dldsctl.storage.run_directory import RunDirectory
from dldsctl.training.settings import RunSettings

BOOTSTRAP_RESAMPLES = 2000


def load_metrics(directory: Path, metric: str | None = None) -> pd.DataFrame | None:
    """A run's metrics.csv (None without rows). Columns a run stored before them lacks
    (``final_success_rate``, ``action_std``, ``optimizer_steps``) are empty; ``metric``
    ``normalised_return`` adds that column (``with_normalised_return``)."""
    path = RunDirectory(directory).metrics
    if not path.is_file():
        return None
    try:
        frame = pd.read_csv(io.BytesIO(read_plain(path)))
    except (
        UnicodeDecodeError,
        pd.errors.ParserError,
        pd.errors.EmptyDataError,
        OSError,
        UsageError,  # a FIFO or a device in its place
    ):
        return None  # a damaged file: ``store.damage`` names it for a finished run
    if not len(frame):
        return None
    for column in metrics_row.header():
        if column not in frame:
            frame[column] = np.nan
    if metric == NORMALISED_RETURN:
        frame = with_normalised_return(directory, frame)
    return frame


def success_counts(frame: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """Each iteration's successful training episodes and episodes: the success rate is a
    fraction of the iteration's episodes, so the counts are exact, and runs with equal counts
    tie exactly where their float means may differ in the last bit."""
    episodes = np.diff(frame["episodes"].to_numpy(dtype=np.int64), prepend=0)
    successes = np.rint(frame["success_rate"].to_numpy(dtype=float) * episodes).astype(np.int64)
    return successes, episodes


#: The figure metric that divides a run's average discounted return by the scripted expert's
#: under the run's goal protocol (``storage/references.py``).
NORMALISED_RETURN = "normalised_return"


def with_normalised_return(directory: Path, frame: pd.DataFrame) -> pd.DataFrame:
    """``frame`` with the column ``normalised_return``: average discounted return over the
    expert's (its reference, cached in the run's store, ``<results>/references/``)."""
    from dldsctl.storage.references import reference_return

    cfg = config_file.read_config(directory)
    results = directory.parents[3]  # <results>/<experiment>/<task>/<variant>/seed-<n>
    reference = reference_return(results, RunSettings.of(cfg))
    return frame.assign(**{NORMALISED_RETURN: frame["average_discounted_return"] / reference})


def metric_holes(directory: Path, frame: pd.DataFrame, metric: str) -> list[int]:
    """Iterations whose ``metric`` cell is empty or NaN although the run writes one there.

    Training columns are written at every iteration; the evaluation columns where the run's
    config.yaml schedules an evaluation (not checked for a run without a readable config).
    """
    missing = frame[metric].isna()
    if metric in metrics_row.sparse_columns():
        try:
            cfg = config_file.read_config(directory)
            schedule = RunSettings.of(cfg).schedule
            expected = frame["iteration"].map(lambda i: schedule.evaluates_at(int(i)))
        except (UsageError, KeyError, TypeError, ValueError):
            return []
        missing &= expected.astype(bool)
    return [int(i) for i in frame.loc[missing, "iteration"]]


def holes_warning(directory: Path, metric: str, holes: list[int], consequence: str) -> str:
    """One line: which iterations of which file lack ``metric``, and what that does."""
    shown = ", ".join(map(str, holes[:8])) + (", …" if len(holes) > 8 else "")
    return (
        f"{directory / 'metrics.csv'}: {metric} is empty or NaN at iteration(s) {shown}; "
        f"{consequence}"
    )


def bootstrap_ci(
    samples: np.ndarray, statistic=np.mean, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """95% percentile-bootstrap interval of ``statistic`` over axis 0 (seeds).

    With one seed, or seeds that agree exactly, the interval collapses onto the statistic.
    """
    from scipy import stats  # loaded by the commands that bootstrap, not by status or show

    samples = np.asarray(samples, dtype=float)
    point = statistic(samples, axis=0)
    if samples.shape[0] < 2:
        return point, point
    res = stats.bootstrap(
        (samples,),
        statistic,
        axis=0,
        n_resamples=BOOTSTRAP_RESAMPLES,
        confidence_level=0.95,
        method="percentile",
        rng=np.random.default_rng(seed),
    )
    low = np.where(np.isfinite(res.confidence_interval.low), res.confidence_interval.low, point)
    high = np.where(np.isfinite(res.confidence_interval.high), res.confidence_interval.high, point)
    return np.minimum(low, point), np.maximum(high, point)


def iqm(samples: np.ndarray, axis: int = 0) -> np.ndarray:
    """Interquartile mean: the mean of the middle 50% (scipy's trim_mean at 25%)."""
    from scipy import stats

    return stats.trim_mean(samples, 0.25, axis=axis)


@dataclass
class Curve:
    """A variant's metric over a common episode grid, aggregated over its seeds."""

    episodes: np.ndarray
    mean: np.ndarray
    low: np.ndarray
    high: np.ndarray
    seeds: int


def aligned(frames: list[pd.DataFrame], metric: str) -> tuple[np.ndarray, np.ndarray]:
    """Seeds on a common episode grid: the episodes every seed reached, interpolated.

    Returns the grid (G,) and the values (seeds, G).
    """
    frames = [f.dropna(subset=[metric]) for f in frames]
    frames = [f for f in frames if len(f)]
    if not frames:
        return np.array([]), np.zeros((0, 0))
    grid = frames[0]["episodes"].to_numpy(dtype=float)
    horizon = min(f["episodes"].max() for f in frames)
    grid = grid[grid <= horizon]
    values = np.stack(
        [np.interp(grid, f["episodes"].to_numpy(float), f[metric].to_numpy(float)) for f in frames]
    )
    return grid, values


def curve(frames: list[pd.DataFrame], metric: str) -> Curve | None:
    grid, values = aligned(frames, metric)
    if not len(grid):
        return None
    low, high = bootstrap_ci(values)
    return Curve(grid, values.mean(0), low, high, values.shape[0])


def final_column(directory: Path, frame: pd.DataFrame, metric: str) -> str:
    """The column a run's final value comes from: for success rates the deterministic
    evaluation, if the run has one or its config schedules one."""
    if metric != "success_rate":
        return metric
    if frame["eval_success_rate"].notna().any():
        return "eval_success_rate"
    try:
        cfg = config_file.read_config(directory)
        evaluates = bool(cfg["eval_every"] and cfg["eval_episodes"])
    except (UsageError, KeyError):
        evaluates = False
    return "eval_success_rate" if evaluates else metric


def final_value(directory: Path, frame: pd.DataFrame, metric: str) -> tuple[float | None, str]:
    """The run's final value (None if it has none) and a warning line ("" if all is well):
    the last filled cell of ``final_column``, named when cells after it are empty or NaN."""
    column = final_column(directory, frame, metric)
    filled = frame.loc[frame[column].notna()]
    last = filled["iteration"].max() if len(filled) else 0
    holes = [h for h in metric_holes(directory, frame, column) if h > last]
    if not len(filled):
        return None, holes_warning(directory, column, holes, "the run is left out of the table")
    warning = holes_warning(directory, column, holes, "the table uses the last value before them")
    return float(filled[column].iloc[-1]), warning if holes else ""


def run_summary(directory: Path, expected: dict | None = None) -> dict:
    """State, iterations, last success rate, ETA, error line and the iterations whose success
    rate is missing (``holes``) of one run directory. ``expected``: the config the run should
    have; a stored run made with other keys is ``stale``, the keys its error line."""
    state = store.run_state(directory)
    out: dict = {
        "state": state,
        "iterations": 0,
        "success": None,
        "eta_s": None,
        "error": "",
        "holes": [],
    }
    if state == "damaged":
        out["error"] = store.damage(directory)
        return out
    stored = expected is not None and state != "missing"
    differ = store.stale_keys(directory, expected) if stored else []
    if differ:
        out["state"], out["error"] = "stale", f"made with other {', '.join(differ)}"
        state = "stale"
    frame = load_metrics(directory)
    out["holes"] = metric_holes(directory, frame, "success_rate") if frame is not None else []
    if frame is not None:
        out["iterations"] = int(frame["iteration"].iloc[-1])
        out["success"] = float(frame["success_rate"].iloc[-1])
        if state != "done" and RunDirectory(directory).config.exists():
            cfg = config_file.read_config(directory)
            remaining = max(0, cfg["total_steps"] - int(frame["env_steps"].iloc[-1]))
            rate = float(frame["env_steps_per_s"].tail(5).mean())
            out["eta_s"] = remaining / rate if rate > 0 else None
    if state == "failed":
        try:
            text = RunDirectory(directory).error_log.read_text(errors="replace")
        except OSError as exc:
            text = f"error.log cannot be read ({exc.strerror})"
        lines = [ln for ln in text.splitlines() if ln.strip()]
        out["error"] = lines[-1] if lines else "failed"
    return out
