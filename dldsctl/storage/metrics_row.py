"""The metrics row: every column of metrics.csv declared once, and the store formats it makes.

A column's declaration gives its name, meaning, unit, whether it counts (whole numbers), its
bounds, whether it measures the clock (it then differs between identical runs) or is written
only at some iterations (``sparse``), the y-axis label where a figure may plot it, and the
store format that added it (``since``). Everything else derives from this list: the CSV header
a run writes, the headers a reader accepts (every format a released dldsctl wrote), the
integrity checks of a row, the figure metrics and their labels, and docs/store.md's table
(``tests/test_docs.py`` holds it to ``markdown_table``).

Adding a column is one ``Column`` here with ``since`` one above ``FORMAT``'s, plus the cell in
the trainer's row (its producer). Runs stored in an older format stay readable: their rows
leave the newer cells empty, and such a run resumes with its old rows kept.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Column:
    """One column of metrics.csv."""

    name: str
    meaning: str
    unit: str = ""
    whole: bool = False
    low: float | None = None
    high: float | None = None
    clock: bool = False
    sparse: bool = False
    label: str | None = None
    since: int = 1

    def problem(self, value: float) -> str:
        """Why ``value`` (finite) cannot be this column's cell, or ""."""
        if self.whole and value != int(value):
            return f"{self.name} is {value:g}, not a whole number"
        if (self.low is not None and value < self.low) or (
            self.high is not None and value > self.high
        ):
            return f"{self.name} is {value:g}, outside {self.bounds()}"
        return ""

    def bounds(self) -> str:
        low = "-inf" if self.low is None else f"{self.low:g}"
        high = "inf" if self.high is None else f"{self.high:g}"
        return f"[{low}, {high}]"


_FRACTION = {"low": 0.0, "high": 1.0}

#: The columns of the newest format, in the header's order.
COLUMNS: tuple[Column, ...] = (
    Column("iteration", "the iteration, 1, 2, …", whole=True, low=1),
    Column("env_steps", "env steps of the run so far", "steps", whole=True, low=1),
    Column("episodes", "training episodes of the run so far", whole=True, low=1),
    Column(
        "success_rate",
        "fraction of the iteration's episodes in which Metaworld reported success at any step",
        label="success rate",
        **_FRACTION,
    ),
    Column(
        "final_success_rate",
        "fraction of the iteration's episodes successful at their last step",
        label="success at the last step",
        since=2,
        **_FRACTION,
    ),
    Column(
        "average_return",
        "mean undiscounted return of the iteration's episodes",
        label="average return",
    ),
    Column(
        "average_discounted_return",
        "mean discounted return (γ of the run) of the iteration's episodes",
        label="average discounted return",
    ),
    Column(
        "eval_success_rate",
        "success rate of deterministic (mean-action) episodes on a separate env stream, every "
        "`eval_every` iterations and at the end",
        sparse=True,
        label="evaluation success rate",
        **_FRACTION,
    ),
    Column("eval_return", "mean return of those episodes", sparse=True),
    Column("policy_loss", "PPO's clipped surrogate loss, averaged over the update"),
    Column("value_loss", "the critic's squared error, averaged over the update", low=0.0),
    Column("entropy", "the action distribution's entropy, averaged over the update", "nats"),
    Column(
        "approx_kl",
        "approximate KL of the new policy from the old ((r − 1) − log r), averaged over the update",
    ),
    Column("clip_fraction", "fraction of ratios clipped, averaged over the update", **_FRACTION),
    Column(
        "action_std",
        "std each action number is sampled with after the update (per-step and shared noise "
        "combined, averaged over the k × 4 numbers)",
        low=0.0,
        label="action noise std (marginal)",
        since=2,
    ),
    Column(
        "optimizer_steps",
        "Adam steps of the run so far",
        "steps",
        whole=True,
        low=0,
        label="Adam steps",
        since=2,
    ),
    Column("wall_time_s", "wall-clock time of the run so far", "s", low=0.0, clock=True),
    Column(
        "env_steps_per_s", "the iteration's env steps over its time", "steps/s", low=0.0, clock=True
    ),
    Column("env_time_s", "the iteration's time in env steps and resets", "s", low=0.0, clock=True),
    Column("inference_time_s", "the iteration's time choosing actions", "s", low=0.0, clock=True),
    Column("update_time_s", "the iteration's time in the PPO update", "s", low=0.0, clock=True),
)


def latest_format() -> int:
    """The format a run writes now: the newest ``since`` among the columns."""
    return max(column.since for column in COLUMNS)


def header(version: int | None = None) -> list[str]:
    """The CSV header of format ``version`` (default: the newest): its columns in order."""
    version = latest_format() if version is None else version
    return [column.name for column in COLUMNS if column.since <= version]


def format_of(names: list[str]) -> int | None:
    """The format whose header is ``names``, or None (not a dldsctl metrics file)."""
    for version in range(1, latest_format() + 1):
        if names == header(version):
            return version
    return None


def newer_than(version: int) -> set[str]:
    """The columns that format ``version`` lacks (empty in its rows)."""
    return {column.name for column in COLUMNS if column.since > version}


def clock_columns() -> list[str]:
    """The columns that measure the clock and so differ between identical runs."""
    return [column.name for column in COLUMNS if column.clock]


def sparse_columns() -> list[str]:
    """The columns written only at the iterations that evaluate."""
    return [column.name for column in COLUMNS if column.sparse]


def axis_labels() -> dict[str, str]:
    """Each plottable column's y-axis label."""
    return {column.name: column.label for column in COLUMNS if column.label is not None}


#: Per column of a file's format: its declaration and whether its cell may be empty.
RowRules = dict[str, tuple[Column, bool]]


def row_rules(version: int) -> RowRules:
    """The rules of a row of format ``version``, worked out once per file: each column's
    declaration, and whether its cell may be empty (a sparse or clock column, or one the
    format predates)."""
    newer = newer_than(version)
    return {c.name: (c, c.sparse or c.clock or c.name in newer) for c in COLUMNS}


def row_problem(cells: dict[str, str], number: int, rules: RowRules) -> str:
    """What is wrong with row ``number`` of a metrics file whose format gives ``rules`` (""
    if nothing): a cell that is not a finite number where one is written, a fractional count,
    a value outside its column's bounds, another iteration number."""
    for name, cell in cells.items():
        c, may_be_empty = rules[name]
        if cell == "" and may_be_empty:
            continue
        try:
            value = float(cell)
        except ValueError:
            return f"{name} is '{cell[:20]}', not a number"
        if not math.isfinite(value):
            return f"{name} is {cell}"
        reason = c.problem(value)
        if reason:
            return reason
    if int(float(cells["iteration"])) != number:
        return f"it is iteration {cells['iteration']}, not {number}"
    return ""


def markdown_table() -> str:
    """docs/store.md's table of the columns."""
    lines = ["| column | meaning | unit | bounds | format |", "|---|---|---|---|---|"]
    for c in COLUMNS:
        flags = (("whole", c.whole), ("clock", c.clock), ("sparse", c.sparse))
        notes = [name for name, on in flags if on]
        meaning = c.meaning + (f" ({', '.join(notes)})" if notes else "")
        lines.append(f"| `{c.name}` | {meaning} | {c.unit} | {c.bounds()} | {c.since} |")
    return "\n".join(lines) + "\n"
