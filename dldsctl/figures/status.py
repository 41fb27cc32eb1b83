"""The runs of figures as ``dldsctl status`` lists them: each run once (figures share runs),
its state, progress and ETA, and the warnings its files call for."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dldsctl.figures.aggregate import holes_warning, run_summary
from dldsctl.figures.recipes import runs_of
from dldsctl.figures.spec import expand


@dataclass(frozen=True)
class RunLine:
    """One run of a figure: where it is, and ``run_summary``'s state, iterations, last
    success rate, ETA (s) and error line."""

    task: str
    variant: str
    seed: int
    summary: dict[str, Any]


def status_lines(figures: dict[str, Any], results: Path) -> tuple[list[RunLine], list[str]]:
    """The runs of ``figures`` (name → resolved figure) in the store, each once, and one
    warning per damaged run or run with holes in its success rate."""
    seen: set[Path] = set()
    lines, warnings = [], []
    for figure in figures.values():
        expected = {d: cfg for cfg, d in expand(figure, results)}
        for r in runs_of(figure, results):
            if r.directory in seen:
                continue
            seen.add(r.directory)
            s = run_summary(r.directory, expected[r.directory])
            if s["state"] == "damaged":
                warnings.append(f"{s['error']}; the run is left out of figures and tables")
                s["error"] = "damaged: see below"
            if s["holes"]:
                warnings.append(
                    holes_warning(r.directory, "success_rate", s["holes"], "shown as nan")
                )
            lines.append(RunLine(r.address.task, r.address.variant, r.address.seed, s))
    return lines, warnings
