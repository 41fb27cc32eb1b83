"""Figure recipes: from a resolved figure and the run store to curves, tables and files."""

from __future__ import annotations

import csv
import io
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dldsctl.errors import UsageError
from dldsctl.figures import aggregate as res
from dldsctl.figures import statistics as st
from dldsctl.figures.spec import Figure, Variant, expand
from dldsctl.figures.statistics import ScoreSet
from dldsctl.files import ensure_writable_dir, write_atomic
from dldsctl.storage import config_file, store
from dldsctl.storage.address import RunAddress
from dldsctl.storage.run_directory import RunDirectory


@dataclass(frozen=True)
class FigureRun:
    """One run of a figure: its variant (with the label the figure gives it), address and the
    config it should have been made with."""

    variant: Variant
    address: RunAddress
    directory: Path
    cfg: dict

    def unusable(self) -> str:
        """Why the stored run is left out of plots and tables ("" if it is not): damaged
        (marked done, its files disagree) or stale (made with other keys than the figure's)."""
        if RunDirectory(self.directory).done.exists():
            damaged = store.damage(self.directory)
            if damaged:
                return f"{damaged}; the run is left out"
        stale = store.stale_keys(self.directory, self.cfg)
        if stale:
            return f"{config_file.stale_message(self.directory, stale)}; the run is left out"
        return ""


@contextmanager
def _atomic_csv(path: Path) -> Iterator[io.StringIO]:
    """A text buffer that becomes ``path`` atomically when the block ends without error (an
    older file stays whole when writing fails)."""
    buffer = io.StringIO(newline="")
    yield buffer
    write_atomic(path, buffer.getvalue().encode())


def runs_of(figure: Figure, results: Path) -> list[FigureRun]:
    """Every run of the figure in the store under ``results`` (from ``Figure.runs``)."""
    configs = {d: cfg for cfg, d in expand(figure, results)}
    return [FigureRun(v, a, a.path(results), configs[a.path(results)]) for v, a in figure.runs()]


def _by_panel(runs: list[FigureRun]) -> list[tuple[str, Variant, list[FigureRun]]]:
    """The runs grouped by task and variant, in the figure's order: (task, variant, runs)."""
    groups: dict[tuple[str, str], list[FigureRun]] = {}
    for r in runs:
        groups.setdefault((r.address.task, r.address.variant), []).append(r)
    return [(task, group[0].variant, group) for (task, _), group in groups.items()]


def missing_runs(runs: list[FigureRun]) -> list[FigureRun]:
    """The runs without metrics (a damaged finished run is not missing: it is named apart)."""
    return [
        r
        for r in runs
        if store.run_state(r.directory) != "damaged" and res.load_metrics(r.directory) is None
    ]


@dataclass
class Drawing:
    """What ``draw`` made: the files, the runs without metrics, and one warning line per run
    whose plotted metric has holes (left out of its curve)."""

    paths: list[Path]
    missing: list[FigureRun]
    warnings: list[str]


def draw(figure: Figure, profile: str, results: Path, out: Path) -> Drawing:
    """Plot what exists (into ``out``, created if need be)."""
    runs = runs_of(figure, results)
    panels: dict[str, list] = {}
    rows = []
    warnings = []
    for task, v, group in _by_panel(runs):
        frames = []
        for r in group:
            reason = r.unusable()
            if reason:
                warnings.append(reason)
                continue
            frame = res.load_metrics(r.directory, figure.metric)
            if frame is None:
                continue
            frames.append(frame)
            holes = res.metric_holes(r.directory, frame, figure.metric)
            if holes:
                warnings.append(
                    res.holes_warning(
                        r.directory, figure.metric, holes, "those points are left out"
                    )
                )
        c = res.curve(frames, figure.metric)
        if c is None:
            continue
        panels.setdefault(task, []).append((v.label, c))
        for i in range(len(c.episodes)):
            rows.append(
                [
                    figure.name,
                    profile,
                    task,
                    v.name,
                    v.label,
                    c.seeds,
                    int(c.episodes[i]),
                    c.mean[i],
                    c.low[i],
                    c.high[i],
                ]
            )
    missing = missing_runs(runs)
    if not panels:
        return Drawing([], missing, warnings)
    ensure_writable_dir(out, "output directory ")
    from dldsctl.figures.plots import plot_figure  # matplotlib: only when drawing

    stem = out / f"{figure.name}-{profile}"
    paths = plot_figure(figure.title, figure.metric, panels, stem)
    sidecar = stem.with_suffix(".csv")
    with _atomic_csv(sidecar) as f:
        w = csv.writer(f)
        w.writerow(
            [
                "figure",
                "profile",
                "task",
                "variant",
                "label",
                "seeds",
                "episodes",
                f"mean_{figure.metric}",
                "ci_low",
                "ci_high",
            ]
        )
        w.writerows(rows)
    return Drawing([*paths, sidecar], missing, warnings)


def final_table(
    figure: Figure, profile: str, results: Path, warnings: list[str] | None = None
) -> list[dict]:
    """Final success rate (or metric) per task and variant over its finished runs: mean and
    IQM with 95% CIs.

    ``warnings`` receives one line per run whose final value comes from an earlier row than
    its last because the cells after it are empty or NaN.
    """
    out = []
    for task, v, group in _by_panel(runs_of(figure, results)):
        values = []
        for r in group:
            reason = r.unusable()
            if reason and warnings is not None:
                warnings.append(reason)
            if reason or not RunDirectory(r.directory).done.exists():
                continue  # ``unusable`` has checked a finished run's files already
            frame = res.load_metrics(r.directory, figure.metric)
            if frame is None:
                continue
            value, warning = res.final_value(r.directory, frame, figure.metric)
            if warning and warnings is not None:
                warnings.append(warning)
            if value is not None:
                values.append(value)
        if not values:
            out.append({"task": task, "variant": v.label, "seeds": 0})
            continue
        arr = np.array(values)[:, None]
        mean_lo, mean_hi = res.bootstrap_ci(arr, np.mean)
        iqm_lo, iqm_hi = res.bootstrap_ci(arr, res.iqm)
        out.append(
            {
                "task": task,
                "variant": v.label,
                "seeds": len(values),
                "mean": float(arr.mean()),
                "mean_low": float(mean_lo[0]),
                "mean_high": float(mean_hi[0]),
                "iqm": float(res.iqm(arr)[0]),
                "iqm_low": float(iqm_lo[0]),
                "iqm_high": float(iqm_hi[0]),
            }
        )
    return out


TABLE_COLUMNS = [
    "task",
    "variant",
    "seeds",
    "mean",
    "mean_low",
    "mean_high",
    "iqm",
    "iqm_low",
    "iqm_high",
]


@dataclass
class Tabulation:
    """What ``tabulate`` made: the Markdown text, the files and the warning lines."""

    text: str
    paths: list[Path]
    warnings: list[str]


def tabulate(figure: Figure, profile: str, results: Path, out: Path) -> Tabulation:
    """``final_table`` as Markdown and CSV in ``out`` (``<fig>-<profile>-table.md/.csv``).

    UsageError when the figure has no finished run yet.
    """
    warnings: list[str] = []
    rows = final_table(figure, profile, results, warnings)
    if not any(r["seeds"] for r in rows):
        why = f" ({warnings[0]})" if warnings else ""
        raise UsageError(
            f"no finished runs of {figure.name} ({profile}) under {results}{why}; "
            f"make them with: dldsctl reproduce {figure.name} --profile {profile}"
        )
    metric = (
        "final success rate" if figure.metric.endswith("success_rate") else f"final {figure.metric}"
    )
    lines = [
        f"{figure.name} ({profile}): {metric}",
        "",
        "| task | variant | seeds | mean [95% CI] | IQM [95% CI] |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        if not r["seeds"]:
            lines.append(f"| {r['task']} | {r['variant']} | 0 | – | – |")
            continue
        lines.append(
            f"| {r['task']} | {r['variant']} | {r['seeds']} | {r['mean']:.2f} "
            f"[{r['mean_low']:.2f}, {r['mean_high']:.2f}] | {r['iqm']:.2f} "
            f"[{r['iqm_low']:.2f}, {r['iqm_high']:.2f}] |"
        )
    text = "\n".join(lines)
    folder = ensure_writable_dir(out, "output directory ")
    stem = folder / f"{figure.name}-{profile}-table"
    markdown, table = stem.with_suffix(".md"), stem.with_suffix(".csv")
    write_atomic(markdown, (text + "\n").encode())
    with _atomic_csv(table) as f:
        w = csv.DictWriter(f, fieldnames=TABLE_COLUMNS, restval="")
        w.writeheader()
        w.writerows(rows)
    return Tabulation(text, [markdown, table], warnings)


AGGREGATE_COLUMNS = ["kind", "measure", "task", "variant", "statistic", "value", "low", "high"]


def _reference(figure: Figure) -> str | None:
    """The variant the others are compared with: the figure's ``reference``, else its first
    plain dLDS variant."""
    if figure.reference is not None:
        return figure.reference
    plain = [v for v in figure.variants if v.algo == "dlds" and not v.overrides]
    found = plain or [v for v in figure.variants if v.algo == "dlds"]
    return found[0].label if found else None


def _threshold_lines(scores, reference: str) -> list[str]:
    """The paper's thresholded success at every τ at once: where the reference's performance
    profile of the normalised return is above, below or level with each other variant's, and
    the τ at which that flips."""
    if reference not in scores.scores["return"]:
        return []
    points, _ = st.profiles(scores, "return")
    lines = [
        "",
        f"Thresholded normalised return (fraction of runs above τ, {len(st.TAUS)} thresholds τ in "
        f"[0, 1]): where {reference} is ahead of each variant and where the verdict flips:",
        "",
        f"| variant | {reference} ahead at | behind at | level at | flips at τ |",
        "|---|---|---|---|---|",
    ]
    for verdict in st.threshold_verdicts(points, reference):
        flips = ", ".join(f"{t:.3f}" for t in verdict.flips) or "never"
        lines.append(
            f"| {verdict.variant} | {verdict.ahead} | {verdict.behind} | {verdict.level} | "
            f"{flips} |"
        )
    return lines


def _cell(row: dict | None) -> str:
    return "–" if row is None else f"{row['value']:.2f} [{row['low']:.2f}, {row['high']:.2f}]"


#: The column names of the aggregate tables, by measure.
_MEASURE_NAMES = {"train": "train", "eval": "eval", "return": "norm. return"}


def tabulate_aggregate(
    figure: Figure, profile: str, results: Path, out: Path, reps: int | None = None
) -> Tabulation:
    """rliable's statistics of a figure (``figures/statistics.py``) as Markdown and CSV
    (``<fig>-<profile>-aggregate.md/.csv``) and its performance profiles
    (``<fig>-<profile>-profile.png/.pdf/.csv``), each interval of ``reps`` bootstrap
    resamples (default ``statistics.REPS``). UsageError without finished runs."""
    reps = reps or st.REPS
    scores, left_out = _final_scores(figure, profile, results)
    reference = _reference(figure)
    rows = _aggregate_rows(scores, reference, reps)
    text = _aggregate_markdown(figure, profile, scores, reference, rows, reps)
    folder = ensure_writable_dir(out, "output directory ")
    stem = folder / f"{figure.name}-{profile}-aggregate"
    markdown, table = stem.with_suffix(".md"), stem.with_suffix(".csv")
    write_atomic(markdown, (text + "\n").encode())
    with _atomic_csv(table) as f:
        w = csv.DictWriter(f, fieldnames=AGGREGATE_COLUMNS)
        w.writeheader()
        w.writerows(rows)
    profile_stem = folder / f"{figure.name}-{profile}-profile"
    plots, profile_rows = st.write_profile_plot(
        scores, profile_stem, f"{figure.title}: performance profiles ({profile})", reps
    )
    profile_csv = profile_stem.with_suffix(".csv")
    with _atomic_csv(profile_csv) as f:
        w = csv.writer(f)
        w.writerow(["measure", "variant", "tau", "fraction", "low", "high"])
        w.writerows(profile_rows)
    return Tabulation(text, [markdown, table, *plots, profile_csv], left_out)


def _final_scores(figure: Figure, profile: str, results: Path) -> tuple[ScoreSet, list[str]]:
    """The final scores of the figure's usable runs (a ``statistics.ScoreSet``) and why the
    others were left out; UsageError where none is usable."""
    everything = runs_of(figure, results)
    reasons = {r.directory: r.unusable() for r in everything}
    runs = [r for r in everything if not reasons[r.directory]]
    cells = st.load_cells(runs, lambda r: r.variant.label)
    left_out = [reason for reason in reasons.values() if reason]
    if not cells:
        why = f" ({left_out[0]})" if left_out else ""
        raise UsageError(
            f"no finished runs of {figure.name} ({profile}) under {results}{why}; "
            f"make them with: dldsctl reproduce {figure.name} --profile {profile}"
        )
    tasks = list(dict.fromkeys(r.address.task for r in runs))
    labels = [v.label for v in figure.variants]
    return st.score_set(cells, tasks, labels, {t: figure.seeds_of(t) for t in tasks}), left_out


def _aggregate_rows(scores: ScoreSet, reference: str | None, reps: int) -> list[dict]:
    """Every statistic, per measure: per task, across tasks and, given a reference, the
    probability that it improves on each variant."""
    rows: list[dict] = []
    for measure in st.MEASURES:
        rows += st.per_task(scores, measure, reps) + st.across_tasks(scores, measure, reps)
        if reference is not None:
            rows += st.improvement(scores, measure, reference, reps)
    return rows


def _aggregate_markdown(
    figure: Figure,
    profile: str,
    scores: ScoreSet,
    reference: str | None,
    rows: list[dict],
    reps: int,
) -> str:
    """The aggregate tables as Markdown: a title and the measures' meaning, the per-task
    table, the across-tasks table, the improvement table and thresholds, the notes."""
    find = {(r["kind"], r["measure"], r["task"], r["variant"], r["statistic"]): r for r in rows}
    title = (
        f"{figure.name} ({profile}): final scores, rliable, 95% stratified-bootstrap CIs "
        f"({reps} resamples), {len(scores.tasks)} task(s) × {scores.runs} run(s)"
    )
    ragged = scores.most_runs > scores.runs
    if ragged:
        title += f" across tasks (per task every finished run, up to {scores.most_runs})"
    lines = [
        title,
        "",
        f"train: mean training success of the last {st.TRAIN_TAIL} iterations (the paper's "
        "fig. 2); eval: the last deterministic evaluation; norm. return: the average "
        f"discounted return of the last {st.TRAIN_TAIL} iterations over the scripted expert's "
        "under the run's goal protocol.",
        "",
    ]
    labels = list(scores.variants)
    lines += _per_task_table(scores, labels, find)
    lines += _across_tasks_table(scores, labels, find)
    if reference is not None:
        lines += _improvement_table(labels, reference, find)
        lines += _threshold_lines(scores, reference)
    notes = list(scores.notes)
    if scores.runs < 4:
        notes.append(
            f"with {scores.runs} runs a task, a task's IQM is its mean (a 25% trim of "
            f"{scores.runs} runs removes none); across tasks it trims "
            f"{len(scores.tasks) * scores.runs} runs"
            + ("; a task with more runs is trimmed in its own row" if ragged else "")
        )
    lines += [""] + [f"note: {n}" for n in notes]
    return "\n".join(lines).rstrip()


def _per_task_table(scores: ScoreSet, labels: list[str], find: dict) -> list[str]:
    lines = [
        "| task | variant | "
        + " | ".join(f"{_MEASURE_NAMES[m]} {s}" for m in st.MEASURES for s in ("mean", "IQM"))
        + " |",
        "|---|---|" + "---|" * 2 * len(st.MEASURES),
    ]
    for task in scores.tasks:
        for v in labels:
            got = [find.get(("task", m, task, v, s)) for m in st.MEASURES for s in ("mean", "iqm")]
            lines.append(f"| {task} | {v} | " + " | ".join(_cell(g) for g in got) + " |")
    return lines


def _across_tasks_table(scores: ScoreSet, labels: list[str], find: dict) -> list[str]:
    statistics = ("IQM", "optimality gap")
    lines = [
        "",
        f"Across the {len(scores.tasks)} tasks:",
        "",
        "| variant | "
        + " | ".join(f"{_MEASURE_NAMES[m]} {s}" for m in st.MEASURES for s in statistics)
        + " |",
        "|---|" + "---|" * 2 * len(st.MEASURES),
    ]
    for v in labels:
        got = [
            find.get(("aggregate", m, "all", v, s))
            for m in st.MEASURES
            for s in ("iqm", "optimality_gap")
        ]
        lines.append(f"| {v} | " + " | ".join(_cell(g) for g in got) + " |")
    return lines


def _improvement_table(labels: list[str], reference: str, find: dict) -> list[str]:
    lines = [
        "",
        f"Probability that {reference} improves on each variant (over tasks and runs):",
        "",
        "| variant | " + " | ".join(_MEASURE_NAMES[m] for m in st.MEASURES) + " |",
        "|---|" + "---|" * len(st.MEASURES),
    ]
    for v in labels:
        if v == reference:
            continue
        got = [find.get(("improvement", m, "all", v, f"P({reference} > it)")) for m in st.MEASURES]
        lines.append(f"| {v} | " + " | ".join(_cell(g) for g in got) + " |")
    return lines
