"""The paper's claims as data: experiments.yaml's ``claims:`` list, validated.

A claim names the figure whose runs it reads, its subject (a variant's label), the relation
it states (``verdicts.RELATIONS``), the variants it is compared with, the measure and,
optionally, the tasks (default: the figure's tasks under the profile it is decided in).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dldsctl.env.metaworld import resolve_task
from dldsctl.errors import UsageError, closest
from dldsctl.figures.spec import SpecError
from dldsctl.figures.verdicts import COMPARISONS, RELATIONS

#: What a claim measures on a finished run: ``final``, the training success of its last
#: iterations (the paper's fig. 2 at the end of the budget); ``efficiency``, the area under
#: its training-success curve over the run normalised to [0, 1] (successful episodes of all
#: its episodes); ``return``, the average discounted return of its last iterations (fig. 7).
CLAIM_MEASURES = ("final", "efficiency", "return")


@dataclass(frozen=True)
class Claim:
    id: str
    quote: str  # the paper's words, short
    source: str  # its section or figure
    figure: str
    subjects: tuple[str, ...]  # one label; several only for fails / learns
    relation: str
    against: tuple[str, ...]  # compared with; for fails / learns: the runs that show the
    # task is learnable
    measure: str
    tasks: tuple[str, ...] | None  # canonical names; None: the figure's under the profile

    @property
    def compares(self) -> bool:
        return self.relation in COMPARISONS

    @property
    def labels(self) -> tuple[str, ...]:
        return self.subjects + self.against


def _text(where: str, raw: dict[str, Any], key: str) -> str:
    value = raw.get(key)
    if not isinstance(value, str) or not value.strip():
        raise SpecError(f"{where}.{key}: expected a non-empty string")
    return value


def _labels(where: str, raw: Any) -> tuple[str, ...]:
    values = [raw] if isinstance(raw, str) else raw
    if not isinstance(values, list) or not values or not all(isinstance(v, str) for v in values):
        raise SpecError(f"{where}: expected a variant label or a list of them")
    return tuple(values)


def _claim(doc: dict[str, Any], i: int, raw: Any, path: Path, seen: set[str]) -> Claim:
    where = f"{path}: claims[{i}]"
    if not isinstance(raw, dict):
        raise SpecError(f"{where}: expected a mapping")
    known = {"id", "quote", "source", "figure", "subject", "relation", "against", "measure"}
    unknown = sorted(set(raw) - known - {"tasks"})
    if unknown:
        raise SpecError(f"{where}: unknown key(s) {', '.join(unknown)}")
    cid = _text(where, raw, "id")
    if cid in seen:
        raise SpecError(f"{where}.id: '{cid}' is the id of another claim")
    seen.add(cid)
    where = f"{path}: claim {cid}"
    figure_name = _text(where, raw, "figure")
    figures = doc.get("figures") or {}
    if figure_name not in figures:
        raise SpecError(
            f"{where}.figure: no figure '{figure_name}'{closest(figure_name, list(figures))}"
        )
    variants = (figures[figure_name] or {}).get("variants") or []
    labels = [v.get("label") for v in variants if isinstance(v, dict)]
    relation = _text(where, raw, "relation")
    if relation not in RELATIONS:
        raise SpecError(f"{where}.relation: '{relation}' is not one of {', '.join(RELATIONS)}")
    subjects = _labels(f"{where}.subject", raw.get("subject"))
    against = _labels(f"{where}.against", raw.get("against"))
    if relation in COMPARISONS and len(subjects) > 1:
        raise SpecError(f"{where}.subject: one variant for '{relation}'")
    for label in subjects + against:
        if label not in labels:
            raise SpecError(f"{where}: '{label}' is not a label of {figure_name} ({labels})")
    if set(subjects) & set(against):
        raise SpecError(f"{where}: a variant is both subject and against")
    measure = _text(where, raw, "measure")
    if measure not in CLAIM_MEASURES:
        raise SpecError(f"{where}.measure: '{measure}' is not one of {', '.join(CLAIM_MEASURES)}")
    tasks = None
    if "tasks" in raw:
        if not isinstance(raw["tasks"], list) or not raw["tasks"]:
            raise SpecError(f"{where}.tasks: expected a list of task names")
        try:
            tasks = tuple(resolve_task(str(t)).name for t in raw["tasks"])
        except UsageError as exc:
            raise SpecError(f"{where}.tasks: {exc}") from None
    return Claim(
        cid,
        _text(where, raw, "quote"),
        _text(where, raw, "source"),
        figure_name,
        subjects,
        relation,
        against,
        measure,
        tasks,
    )


def load_claims(doc: dict[str, Any], path: Path) -> list[Claim]:
    """Every claim of the experiments file ``doc`` (read from ``path``); SpecError names the
    claim and key of the first that is malformed, and a file without claims."""
    raw = doc.get("claims")
    if not isinstance(raw, list) or not raw:
        raise SpecError(f"{path}: claims: expected a non-empty list of claims")
    seen: set[str] = set()
    return [_claim(doc, i, c, path, seen) for i, c in enumerate(raw)]
