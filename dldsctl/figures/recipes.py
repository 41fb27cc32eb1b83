"""Figure recipes: from a resolved figure and the run store to curves, tables and files."""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dldsctl.errors import ensure_writable_dir
from dldsctl.figures import aggregate as res
from dldsctl.figures.spec import Figure
from dldsctl.runs import store


@dataclass
class RunRef:
    task: str
    variant: str
    label: str
    seed: int
    directory: Path


def runs_of(figure: Figure, profile: str, results: Path) -> list[RunRef]:
    refs = []
    for task in figure.tasks:
        for v in figure.variants:
            for seed in range(figure.seeds):
                d = results / profile / task / v.name / f"seed-{seed}"
                refs.append(RunRef(task, v.name, v.label, seed, d))
    return refs


def missing_runs(refs: list[RunRef]) -> list[RunRef]:
    return [r for r in refs if res.load_metrics(r.directory) is None]


@dataclass
class Drawing:
    """What ``draw`` made: the files, the runs without metrics, and one warning line per run
    whose plotted metric has holes (left out of its curve)."""

    paths: list[Path]
    missing: list[RunRef]
    warnings: list[str]


def draw(figure: Figure, profile: str, results: Path, out: Path) -> Drawing:
    """Plot what exists (into ``out``, created if need be)."""
    from dldsctl.figures.plots import plot_figure

    refs = runs_of(figure, profile, results)
    panels: dict[str, list] = {}
    rows = []
    warnings = []
    for task in figure.tasks:
        for v in figure.variants:
            frames = []
            for r in refs:
                if r.task != task or r.variant != v.name:
                    continue
                frame = res.load_metrics(r.directory)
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
    missing = missing_runs(refs)
    if not panels:
        return Drawing([], missing, warnings)
    ensure_writable_dir(out, "output directory ")
    stem = out / f"{figure.name}-{profile}"
    paths = plot_figure(figure.title, figure.metric, panels, stem)
    sidecar = stem.with_suffix(".csv")
    with open(sidecar, "w", newline="") as f:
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
    """Final success rate (or metric) per task and variant: mean and IQM with 95% CIs.

    ``warnings`` receives one line per run whose final value comes from an earlier row than
    its last because the cells after it are empty or NaN.
    """
    out = []
    for task in figure.tasks:
        for v in figure.variants:
            values = []
            for seed in range(figure.seeds):
                d = results / profile / task / v.name / f"seed-{seed}"
                frame = res.load_metrics(d)
                if frame is None or store.run_state(d) != "done":
                    continue
                value, warning = res.final_value(d, frame, figure.metric)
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
