"""Ad-hoc comparisons of stored runs that no figure declares: runs named by globs over
``<experiment>/<task>/<variant>``, grouped by experiment and variant, with the statistics of
the claims (final success and sample efficiency as exact counts, P(improvement) with a
stratified bootstrap) and a figure of their curves."""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dldsctl.errors import UsageError
from dldsctl.figures import aggregate as res
from dldsctl.figures import verdicts as vd
from dldsctl.figures.claims import run_scores, short
from dldsctl.figures.plots import plot_figure
from dldsctl.files import ensure_writable_dir, write_atomic
from dldsctl.storage import store
from dldsctl.storage.store import RUN_DEPTH


@dataclass
class Group:
    """The finished runs of one experiment and variant, by task."""

    label: str  # <experiment>/<variant>
    runs: dict[str, list[Path]] = field(default_factory=dict)


@dataclass
class Comparison:
    text: str
    paths: list[Path]


def select(results: Path, selections: list[str]) -> tuple[list[Group], list[str]]:
    """The groups of finished runs the globs name (in the order first matched) and a line for
    each run left out (damaged, or not finished); UsageError for a glob that names none."""
    groups: dict[str, Group] = {}
    warnings: list[str] = []
    for selection in selections:
        parts = selection.strip("/").split("/")
        if len(parts) != RUN_DEPTH - 1 or any(p in ("", ".", "..") for p in parts):
            raise UsageError(
                f"'{selection}': name runs as <experiment>/<task>/<variant> (globs allowed, "
                "e.g. headline-standard/push-v3/dlds*)"
            )
        found = sorted(p for p in results.glob(f"{selection}/seed-*") if p.is_dir())
        if not found:
            raise UsageError(f"'{selection}': no runs under {results}")
        for run in found:
            state = store.run_state(run)
            if state != "done":
                why = store.damage(run) if state == "damaged" else f"{run}: {state}"
                warnings.append(f"{why}; the run is left out")
                continue
            experiment, task, variant = run.relative_to(results).parts[:3]
            group = groups.setdefault(f"{experiment}/{variant}", Group(f"{experiment}/{variant}"))
            group.runs.setdefault(task, []).append(run)
    if not groups:
        raise UsageError(f"no finished runs among {', '.join(selections)}")
    return list(groups.values()), warnings


def legend_labels(labels: list[str]) -> dict[str, str]:
    """Each group's label without what every group shares (the experiment, common keys):
    ``headline-standard/dlds_clip=0.2`` beside ``headline-standard/ppo_clip=0.2`` is ``dlds``."""
    parts = [[label.split("/", 1)[0], *label.split("/", 1)[1].split("_")] for label in labels]
    common = set.intersection(*(set(p) for p in parts)) if len(parts) > 1 else set()
    out = {}
    for label, tokens in zip(labels, parts, strict=True):
        kept = [t for t in tokens if t not in common]
        out[label] = "_".join(kept) if kept else label
    return out


def _interval(values: list[float]) -> tuple[float, float, float]:
    arr = np.array(values, dtype=float)[:, None]
    low, high = res.bootstrap_ci(arr)
    return float(arr.mean()), float(low[0]), float(high[0])


def _fmt(mean: float, low: float, high: float) -> str:
    return f"{mean:.2f} [{low:.2f}, {high:.2f}]"


def compare(groups: list[Group], reference: str, metric: str, out: Path, name: str) -> Comparison:
    """The table and the curves of ``groups`` against the group labelled ``reference``."""
    labels = [g.label for g in groups]
    if reference not in labels:
        raise UsageError(f"--reference {reference}: not one of the compared ({', '.join(labels)})")
    tasks = list(dict.fromkeys(t for g in groups for t in g.runs))
    scores = {
        (g.label, t): [run_scores(res.load_metrics(r)) for r in g.runs.get(t, [])]
        for g in groups
        for t in tasks
    }
    rows, lines = (
        [],
        [
            f"{name}: final training success and sample efficiency (mean [95% bootstrap CI]); "
            f"P: the probability that {reference} improves on the group, over the tasks both ran",
            "",
            "| task | group | runs | final success | sample efficiency |",
            "|---|---|---|---|---|",
        ],
    )
    for t in tasks:
        for g in labels:
            got = scores[(g, t)]
            if not got:
                continue
            final = _interval([float(s["final"]) for s in got])
            efficiency = _interval([float(s["efficiency"]) for s in got])
            lines.append(
                f"| {short(t)} | {g} | {len(got)} | {_fmt(*final)} | {_fmt(*efficiency)} |"
            )
            rows += [[t, g, "final", len(got), *final], [t, g, "efficiency", len(got), *efficiency]]
    lines += ["", f"| group | P({reference} > it), final | P, efficiency |", "|---|---|---|"]
    for g in labels:
        if g == reference:
            continue
        shared = [t for t in tasks if scores[(g, t)] and scores[(reference, t)]]
        if not shared:
            lines.append(f"| {g} | no task in common | |")
            continue
        cells = []
        for measure in ("final", "efficiency"):
            pairs = [
                (
                    [s[measure] for s in scores[(reference, t)]],
                    [s[measure] for s in scores[(g, t)]],
                )
                for t in shared
            ]
            e = vd.improvement(pairs, "ahead", min(min(len(x), len(y)) for x, y in pairs))
            cells.append(_fmt(e.value, e.low, e.high))
            rows.append(["all", g, f"P({reference} > it) {measure}", "", e.value, e.low, e.high])
        lines.append(f"| {g} | {cells[0]} | {cells[1]} |")
    text = "\n".join(lines) + "\n"
    folder = ensure_writable_dir(out, "output directory ")
    stem = folder / name
    panels: dict[str, list] = {}
    legend = legend_labels(labels)
    for t in tasks:
        for g in groups:
            frames = [res.load_metrics(r, metric) for r in g.runs.get(t, [])]
            c = res.curve([f for f in frames if f is not None], metric)
            if c is not None:
                panels.setdefault(t, []).append((legend[g.label], c))
    paths = plot_figure(f"{name}: {metric}", metric, panels, stem)
    write_atomic(stem.with_suffix(".md"), text.encode())
    buffer = io.StringIO(newline="")
    writer = csv.writer(buffer)
    writer.writerow(["task", "group", "statistic", "runs", "value", "low", "high"])
    writer.writerows(rows)
    write_atomic(stem.with_suffix(".csv"), buffer.getvalue().encode())
    return Comparison(text, [*paths, stem.with_suffix(".md"), stem.with_suffix(".csv")])
