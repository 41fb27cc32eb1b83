"""The paper's claims decided from the run store: each claim of experiments.yaml under each
profile, by the rule of ``figures/verdicts.py``, written as ``claims.md``, ``claims.csv`` and
``claims-runs.csv`` (every run a claim read or lacks)."""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any

from dldsctl.figures import aggregate as res
from dldsctl.figures import verdicts as vd
from dldsctl.figures.claim_spec import Claim
from dldsctl.figures.spec import Figure, expand, resolve_figure, runs_in
from dldsctl.figures.statistics import TRAIN_TAIL
from dldsctl.files import ensure_writable_dir, write_atomic
from dldsctl.storage import store

MEASURE_NAMES = {
    "final": "final training success",
    "efficiency": "sample efficiency (area under the training-success curve)",
    "return": "final average discounted return",
}


def run_scores(frame: Any) -> dict[str, Fraction]:
    """A finished run's three measures as exact fractions (``claim_spec.CLAIM_MEASURES``)."""
    successes, episodes = res.success_counts(frame)
    tail = slice(-TRAIN_TAIL, None)
    returns = frame["average_discounted_return"].tail(TRAIN_TAIL).to_numpy(dtype=float)
    return {
        "final": Fraction(int(successes[tail].sum()), int(episodes[tail].sum())),
        "efficiency": Fraction(int(successes.sum()), int(episodes.sum())),
        "return": sum((Fraction(float(r)) for r in returns), Fraction(0)) / len(returns),
    }


@dataclass(frozen=True)
class ClaimRun:
    """A run a claim reads under a profile, and what became of it: ``read``, or the state
    that kept it out (missing, partial, running, failed, stale, damaged)."""

    claim: str
    profile: str
    figure: str
    task: str
    label: str
    seed: int
    directory: Path
    state: str


@dataclass(frozen=True)
class Part:
    """One statistic behind a decision: ``subject`` against ``other`` (a comparison) or
    against the threshold (``other`` empty), on ``task`` or over all (``"all"``)."""

    subject: str
    other: str
    task: str
    estimate: vd.Estimate | None  # None: untestable (no compared run learns)
    runs_subject: int
    runs_other: int

    @property
    def verdict(self) -> str:
        return vd.UNTESTABLE if self.estimate is None else self.estimate.verdict


@dataclass
class Decision:
    """One claim under one profile: its verdict, the comparisons behind it (over all tasks
    and per task, with each task's own verdict) and every run it read or lacked."""

    claim: Claim
    profile: str
    figure: Figure
    verdict: str | None = None  # None: nothing to decide (``note`` says why)
    note: str = ""
    overall: list[Part] = field(default_factory=list)
    per_task: list[Part] = field(default_factory=list)
    task_verdicts: dict[str, str] = field(default_factory=dict)
    runs: list[ClaimRun] = field(default_factory=list)

    @property
    def seeds_needed(self) -> float | None:
        parts = self.overall if self.claim.compares else self.per_task
        needs = [p.estimate.seeds_needed for p in parts if p.estimate and p.estimate.seeds_needed]
        return max(needs) if needs else None


class ScoreCache:
    """Each finished run's scores, read once for every claim and profile."""

    def __init__(self) -> None:
        self._scores: dict[Path, dict[str, Fraction] | None] = {}

    def scores(self, directory: Path) -> dict[str, Fraction] | None:
        if directory not in self._scores:
            frame = res.load_metrics(directory)
            self._scores[directory] = None if frame is None else run_scores(frame)
        return self._scores[directory]


def _state(directory: Path, cfg: dict[str, Any]) -> str:
    state = store.planned_state(directory, cfg)
    return "read" if state == "done" else state


def decide(
    claim: Claim, profile: str, doc: dict[str, Any], path: Path, results: Path, cache: ScoreCache
) -> Decision:
    """``claim`` decided from the runs of its figure under ``profile``."""
    figure = resolve_figure(doc, claim.figure, profile, path)
    decision = Decision(claim, profile, figure)
    tasks = [t for t in (claim.tasks or figure.tasks) if t in figure.tasks]
    if not tasks or not runs_in(doc, claim.figure, profile):
        decision.note = "not run in this profile"
        return decision
    labels = {v.label: v for v in figure.variants}
    wanted = {labels[label].name: label for label in claim.labels}
    scores: dict[tuple[str, str], list[dict[str, Fraction]]] = {}
    for cfg, directory in expand(figure, results):
        task, label = cfg["task"], wanted.get(cfg["variant"])
        if label is None or task not in tasks:
            continue
        state = _state(directory, cfg)
        got = cache.scores(directory) if state == "read" else None
        if state == "read" and got is None:
            state = "damaged"
        decision.runs.append(
            ClaimRun(claim.id, profile, figure.name, task, label, cfg["seed"], directory, state)
        )
        if got is not None:
            scores.setdefault((task, label), []).append(got)
    with_runs = [t for t in tasks if all(scores.get((t, label)) for label in claim.labels)]
    if not with_runs:
        decision.note = "no runs"
        return decision
    if claim.compares:
        _compare(decision, with_runs, scores)
    else:
        _threshold(decision, with_runs, scores)
    return decision


def _learns(scores, task: str, labels) -> bool:
    return vd.learns([s["final"] for label in labels for s in scores[(task, label)]])


def _compare(decision: Decision, tasks: list[str], scores) -> None:
    claim = decision.claim
    subject = claim.subjects[0]
    measure = claim.measure
    pair_verdicts = []
    for other in claim.against:
        testable = []
        for task in tasks:
            xs = [s[measure] for s in scores[(task, subject)]]
            ys = [s[measure] for s in scores[(task, other)]]
            estimate = None
            if measure == "return" or _learns(scores, task, (subject, other)):
                estimate = vd.improvement([(xs, ys)], claim.relation, min(len(xs), len(ys)))
                testable.append((xs, ys))
            decision.per_task.append(Part(subject, other, task, estimate, len(xs), len(ys)))
        estimate = None
        if testable:
            seeds = min(min(len(x), len(y)) for x, y in testable)
            estimate = vd.improvement(testable, claim.relation, seeds)
        n_x = sum(len(x) for x, _ in testable)
        n_y = sum(len(y) for _, y in testable)
        decision.overall.append(Part(subject, other, "all", estimate, n_x, n_y))
        pair_verdicts.append(decision.overall[-1].verdict)
    decision.verdict = vd.combine(pair_verdicts)
    for task in tasks:
        decision.task_verdicts[task] = vd.combine(
            [p.verdict for p in decision.per_task if p.task == task]
        )


def _threshold(decision: Decision, tasks: list[str], scores) -> None:
    claim = decision.claim
    for task in tasks:
        testable = _learns(scores, task, claim.labels)
        for subject in claim.subjects:
            xs = [s[claim.measure] for s in scores[(task, subject)]]
            estimate = vd.against_threshold(xs, claim.relation) if testable else None
            decision.per_task.append(Part(subject, "", task, estimate, len(xs), 0))
        decision.task_verdicts[task] = vd.combine(
            [p.verdict for p in decision.per_task if p.task == task]
        )
    decision.verdict = vd.combine(list(decision.task_verdicts.values()))


# --- the written table -------------------------------------------------------------------


def short(task: str) -> str:
    return task.removesuffix("-v3")


def _number(e: vd.Estimate) -> str:
    return f"{e.value:.2f} [{e.low:.2f}, {e.high:.2f}]"


def _seeds(needed: float | None) -> str:
    if needed is None:
        return ""
    if math.isinf(needed):
        return "no number of seeds would decide it (no difference observed)"
    if needed > 1000:
        return "over 1,000 seeds a cell would decide it"
    return f"about {int(needed)} seeds a cell would decide it"


def cell(d: Decision) -> str:
    """A decision as one Markdown table cell: verdict, the tasks that carry it, the numbers
    and the runs."""
    missing = sum(r.state != "read" for r in d.runs)
    lack = f"; {missing} of {len(d.runs)} runs lacking" if missing else ""
    if d.verdict is None:
        return f"– ({d.note}{lack})"
    parts = [f"**{d.verdict}**"]
    if len(d.task_verdicts) > 1:
        by_task = ", ".join(f"{short(t)} {v}" for t, v in d.task_verdicts.items())
        parts.append(f"per task: {by_task}")
    elif d.task_verdicts:
        parts.append(short(next(iter(d.task_verdicts))))
    if d.claim.compares:
        numbers = [
            f"P vs {p.other} {_number(p.estimate)}" if p.estimate else f"vs {p.other} untestable"
            for p in d.overall
        ]
    else:
        numbers = [
            f"{p.subject} {short(p.task)} {_number(p.estimate)}"
            if p.estimate
            else f"{p.subject} {short(p.task)} untestable"
            for p in d.per_task
        ]
    parts.append("; ".join(numbers))
    read = [r for r in d.runs if r.state == "read"]
    seeds = sorted({len([r for r in read if (r.task, r.label) == k]) for k in _cells(read)})
    parts.append(f"{len(read)} runs, {'–'.join(map(str, sorted({seeds[0], seeds[-1]})))} seeds")
    needed = _seeds(d.seeds_needed) if d.verdict == vd.NOT_SHOWN else ""
    if needed:
        parts.append(needed)
    return " · ".join(parts) + lack


def _cells(runs: list[ClaimRun]) -> set[tuple[str, str]]:
    return {(r.task, r.label) for r in runs}


def markdown(decisions: list[Decision], claims: list[Claim], profiles: list[str]) -> str:
    by = {(d.claim.id, d.profile): d for d in decisions}
    lines = [
        'Each cell: the verdict (`dldsctl claims`; the rule in docs/method.md, "Deciding the '
        "paper's claims\"), the verdict on each task where the claim spans several, the "
        "statistic with its 95% stratified-bootstrap interval (P: the probability that the "
        "claim's subject improves on the other; for fails and learns: the subject's mean), and "
        "the runs read.",
        "",
        "| claim | the paper | " + " | ".join(f"`{p}`" for p in profiles) + " |",
        "|---|---|" + "---|" * len(profiles),
    ]
    for c in claims:
        subject = ", ".join(c.subjects)
        others = ", ".join(c.against)
        against = f" {others}" if c.compares else f" (where {others} may learn it)"
        tasks = ", ".join(short(t) for t in c.tasks) if c.tasks else "the figure's tasks"
        paper = (
            f"“{c.quote}” ({c.source}) — {subject} {c.relation}{against}; {c.figure}, {tasks}; "
            f"{MEASURE_NAMES[c.measure]}"
        )
        cells = [cell(by[(c.id, p)]) for p in profiles]
        lines.append(f"| `{c.id}` | {paper} | " + " | ".join(cells) + " |")
    lacking: dict[tuple[str, str], set[Path]] = {}
    for d in decisions:
        for r in d.runs:
            if r.state != "read":
                lacking.setdefault((r.figure, r.profile), set()).add(r.directory)
    if lacking:
        lines += ["", "Runs the claims read that the store lacks (claims-runs.csv names each):"]
        lines.append("")
        for (fig, profile), dirs in sorted(lacking.items()):
            lines.append(
                f"- {fig} under `{profile}`: {len(dirs)} runs "
                f"(`dldsctl reproduce {fig} --profile {profile}`)"
            )
    return "\n".join(lines) + "\n"


CSV_COLUMNS = (
    "claim",
    "profile",
    "figure",
    "measure",
    "relation",
    "task",
    "subject",
    "other",
    "value",
    "low",
    "high",
    "verdict",
    "runs_subject",
    "runs_other",
    "seeds_needed",
)
RUN_COLUMNS = ("claim", "profile", "figure", "task", "variant", "seed", "state", "run")


def _csv(rows: list[list[Any]], header: tuple[str, ...]) -> bytes:
    buffer = io.StringIO(newline="")
    writer = csv.writer(buffer)
    writer.writerow(header)
    writer.writerows(rows)
    return buffer.getvalue().encode()


def _part_row(d: Decision, p: Part) -> list[Any]:
    e = p.estimate
    numbers = ["", "", ""] if e is None else [f"{e.value:.6f}", f"{e.low:.6f}", f"{e.high:.6f}"]
    needed = "" if e is None or e.seeds_needed is None else str(e.seeds_needed)
    c = d.claim
    head = [c.id, d.profile, c.figure, c.measure, c.relation, p.task, p.subject, p.other]
    return head + numbers + [p.verdict, p.runs_subject, p.runs_other, needed]


def csv_rows(decisions: list[Decision]) -> list[list[Any]]:
    rows = []
    for d in decisions:
        c = d.claim
        head = [c.id, d.profile, c.figure, c.measure, c.relation]
        if d.verdict is None:
            rows.append(head + ["claim", "", "", "", "", "", d.note, "", "", ""])
            continue
        rows.append(head + ["claim", "", "", "", "", "", d.verdict, "", "", ""])
        rows += [_part_row(d, p) for p in d.overall + d.per_task]
    return rows


def run_rows(decisions: list[Decision], results: Path) -> list[list[Any]]:
    return [
        [
            r.claim,
            r.profile,
            r.figure,
            r.task,
            r.label,
            r.seed,
            r.state,
            str(r.directory.relative_to(results)),
        ]
        for d in decisions
        for r in d.runs
    ]


@dataclass
class ClaimsReport:
    decisions: list[Decision]
    text: str
    paths: list[Path]


def report(
    claims: list[Claim],
    profiles: list[str],
    doc: dict[str, Any],
    path: Path,
    results: Path,
    out: Path,
) -> ClaimsReport:
    """Every claim under every profile, decided and written into ``out``."""
    cache = ScoreCache()
    decisions = [decide(c, p, doc, path, results, cache) for c in claims for p in profiles]
    text = markdown(decisions, claims, profiles)
    folder = ensure_writable_dir(out, "output directory ")
    paths = [folder / "claims.md", folder / "claims.csv", folder / "claims-runs.csv"]
    write_atomic(paths[0], text.encode())
    write_atomic(paths[1], _csv(csv_rows(decisions), CSV_COLUMNS))
    write_atomic(paths[2], _csv(run_rows(decisions, results), RUN_COLUMNS))
    return ClaimsReport(decisions, text, paths)
