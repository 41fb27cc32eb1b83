"""experiments.yaml: the paper's figures as data, validated, and expanded into run specs."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from dldsctl.env.metaworld import resolve_task
from dldsctl.errors import UsageError, closest
from dldsctl.figures import DEFAULT_FILE, DEFAULT_PROFILE
from dldsctl.storage import metrics_row
from dldsctl.storage.address import MAX_SEEDS, RunAddress, check_name
from dldsctl.storage.config import (
    check_keys,
    defaults_for,
    parse_value,
    resolve_config,
    variant_name,
)
from dldsctl.training.algos import get_algorithm, is_algorithm

#: Figure metrics computed from a run's columns rather than read: their y-axis labels.
DERIVED_METRICS = {"normalised_return": "discounted return / expert's"}


def metric_labels() -> dict[str, str]:
    """Every figure metric and its y-axis label: the plottable columns of the metrics row
    (``storage/metrics_row.py``), then the derived ones."""
    return {**metrics_row.axis_labels(), **DERIVED_METRICS}


@dataclass(frozen=True)
class Variant:
    """A figure's variant under one profile. ``overrides`` are its keys (the profile's and its
    own, which win); ``baseline`` the profile's ``defaults``: keys whose value its runs were
    made with, set without naming the variant (a profile whose runs predate a key's default)."""

    algo: str
    overrides: dict[str, Any]
    label: str
    baseline: dict[str, Any] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return variant_name(self.algo, self.settings, {**defaults_for(self.algo), **self.baseline})

    @property
    def settings(self) -> dict[str, Any]:
        """Every key the variant's runs set beside the algorithm's defaults."""
        return {**self.baseline, **self.overrides}


@dataclass(frozen=True)
class Figure:
    name: str
    title: str
    metric: str
    tasks: list[str]  # canonical -v3 names
    variants: list[Variant]
    seeds: int
    steps: int
    profile: str  # the profile it is resolved for
    #: the label of the variant the aggregate statistics compare the others with (``None``:
    #: the figure's first plain dLDS variant)
    reference: str | None = None
    #: seeds of the tasks that differ from ``seeds`` (a figure's profile entry ``task_seeds``)
    task_seeds: dict[str, int] = field(default_factory=dict)
    #: the experiment folder of its runs: the profile's name, or the profile it ``extends``
    folder: str = ""

    def seeds_of(self, task: str) -> int:
        return self.task_seeds.get(task, self.seeds)

    def runs(self) -> list[tuple[Variant, RunAddress]]:
        """Every run of the figure, task × variant × seed in that order."""
        return [
            (v, RunAddress(self.folder or self.profile, task, v.name, seed))
            for task in self.tasks
            for v in self.variants
            for seed in range(self.seeds_of(task))
        ]


class SpecError(UsageError):
    """A validation error that names the file, the figure and the key."""


def _expect(where: str, value: Any, kind: type | tuple[type, ...], what: str) -> Any:
    if isinstance(value, bool) and kind in (int, (int, float)):
        raise SpecError(f"{where}: expected {what}, got {type(value).__name__}")
    if not isinstance(value, kind):
        raise SpecError(f"{where}: expected {what}, got {type(value).__name__}")
    return value


def _field(where: str, mapping: dict, key: str) -> Any:
    if key not in mapping:
        raise SpecError(f"{where}: missing '{key}'")
    return mapping[key]


def _tasks(where: str, raw: Any) -> list[str]:
    _expect(where, raw, list, "a list of task names")
    tasks = []
    for i, t in enumerate(raw):
        _expect(f"{where}[{i}]", t, str, "a task name")
        try:
            tasks.append(resolve_task(t).name)
        except UsageError as exc:
            raise SpecError(f"{where}[{i}]: {exc}") from None
    return tasks


class _UniqueKeyLoader(yaml.SafeLoader):
    """PyYAML's safe loader, refusing a key that a mapping holds twice (a second figure of the
    same name would silently replace the first)."""

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                mark = key_node.start_mark
                raise yaml.constructor.ConstructorError(None, None, f"duplicate key '{key}'", mark)
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


def find(spec: Path | None, results: Path) -> Path:
    """The experiments file a command reads: ``spec`` when named, else experiments.yaml beside
    the store ``results``, else in the working directory; UsageError when there is none."""
    if spec is not None:
        return spec
    for candidate in (results.parent / DEFAULT_FILE, DEFAULT_FILE):
        if candidate.is_file():
            return candidate
    raise UsageError(
        f"no {DEFAULT_FILE} beside --results {results} or in the working directory; name one "
        "with --spec FILE"
    )


def load(path: Path = DEFAULT_FILE) -> dict[str, Any]:
    """Parse the YAML; UsageError when it is missing or malformed."""
    if not path.is_file():
        raise UsageError(f"{path}: experiments file not found")
    try:
        doc = yaml.load(path.read_text(), Loader=_UniqueKeyLoader)  # noqa: S506 - a SafeLoader
    except UnicodeDecodeError as exc:
        raise UsageError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = f" (line {mark.line + 1})" if mark is not None else ""
        raise UsageError(f"{path}: malformed YAML{line}: {getattr(exc, 'problem', exc)}") from None
    _expect(str(path), doc, dict, "a mapping with 'profiles' and 'figures'")
    return doc


def figure_names(doc: dict[str, Any]) -> list[str]:
    return list((doc.get("figures") or {}).keys())


def runs_in(doc: dict[str, Any], figure: str, profile: str) -> bool:
    """Whether ``figure`` is run under ``profile``: every figure under a profile of its own,
    under one that ``extends`` another only a figure with an entry for it (the rest are the
    extended profile's)."""
    raw = (doc.get("profiles") or {}).get(profile)
    if not isinstance(raw, dict) or "extends" not in raw:
        return True
    entry = ((doc.get("figures") or {}).get(figure) or {}).get("profiles") or {}
    return isinstance(entry, dict) and profile in entry


def claim_profiles(doc: dict[str, Any], path: Path) -> list[str]:
    """The profiles ``dldsctl claims`` decides under without ``--profile``: the file's
    ``claim_profiles`` (each a profile of it)."""
    raw = doc.get("claim_profiles")
    if not isinstance(raw, list) or not raw or not all(isinstance(p, str) for p in raw):
        raise SpecError(f"{path}: claim_profiles: expected a non-empty list of profile names")
    profiles = list((doc.get("profiles") or {}).keys())
    for p in raw:
        if p not in profiles:
            raise SpecError(f"{path}: claim_profiles: no profile '{p}'{closest(p, profiles)}")
    return raw


def _overrides(where: str, algo: str, raw: dict[str, Any]) -> dict[str, Any]:
    """``raw`` config overrides of ``algo``, typed and checked against its keys."""
    defaults = defaults_for(algo)
    out = {}
    for key, value in raw.items():
        if key not in defaults:
            raise SpecError(
                f"{where}.{key}: unknown override key for '{algo}' "
                f"(valid: {', '.join(sorted(defaults))})"
            )
        try:
            out[key] = parse_value(key, str(value), defaults[key])
        except UsageError as exc:
            raise SpecError(f"{where}.{key}: {exc}") from None
    return out


def resolve_figure(
    doc: dict[str, Any], name: str, profile: str | None, path: Path = DEFAULT_FILE
) -> Figure:
    """Validate figure ``name`` and resolve it for ``profile`` (None: the figure's own
    ``profile`` key, else the default profile, lite)."""

    where = str(path)
    profiles = _expect(f"{where}: profiles", _field(where, doc, "profiles"), dict, "a mapping")
    figures = _expect(f"{where}: figures", _field(where, doc, "figures"), dict, "a mapping")
    if name not in figures:
        raise UsageError(f"{where}: no figure '{name}'{closest(name, list(figures))}")
    fw = f"{where}: {name}"
    fig = _expect(fw, figures[name], dict, "a mapping")
    declared = fig.get("profile")
    if declared is not None:
        _expect(f"{fw}.profile", declared, str, "a string")
        if declared not in profiles:
            raise SpecError(
                f"{fw}.profile: no profile '{declared}'{closest(declared, list(profiles))}"
            )
    if profile is None:
        profile = declared if declared is not None else DEFAULT_PROFILE
        if profile not in profiles:  # the default, lite, which this file need not have
            raise UsageError(
                f"{where}: {name} names no profile and there is no '{profile}' profile; give "
                f"--profile (one of {', '.join(profiles)})"
            )
    if profile not in profiles:
        raise UsageError(f"{where}: no profile '{profile}'{closest(profile, list(profiles))}")
    try:
        check_name(profile, "profile")  # the experiment folder of the profile's runs
    except UsageError as exc:
        raise SpecError(f"{where}: profiles: {exc}") from None
    metric = _expect(f"{fw}.metric", _field(fw, fig, "metric"), str, "a string")
    if metric not in metric_labels():
        known = ", ".join(metric_labels())
        raise SpecError(f"{fw}.metric: unknown metric '{metric}' (one of {known})")
    base, folder = _profile(where, profiles, profile)
    own = _expect(f"{fw}.profiles", fig.get("profiles") or {}, dict, "a mapping")
    prof = {
        **base,
        **_expect(f"{fw}.profiles.{profile}", own.get(profile) or {}, dict, "a mapping"),
    }
    pw = f"{fw} (profile {profile})"
    seeds = _expect(f"{pw}.seeds", _field(pw, prof, "seeds"), int, "an integer")
    steps = _expect(f"{pw}.steps", _field(pw, prof, "steps"), int, "an integer")
    if seeds < 1 or steps < 1:
        raise SpecError(f"{pw}: seeds and steps must be positive")
    if seeds > MAX_SEEDS:
        raise SpecError(f"{pw}.seeds: at most {MAX_SEEDS}, got {seeds}")
    profile_overrides = _expect(
        f"{where}: profiles.{profile}.overrides", prof.get("overrides") or {}, dict, "a mapping"
    )
    profile_defaults = _expect(
        f"{where}: profiles.{profile}.defaults", prof.get("defaults") or {}, dict, "a mapping"
    )
    declared = _tasks(f"{fw}.tasks", _field(fw, fig, "tasks"))
    tasks = _tasks(f"{fw}.profiles.{profile}.tasks", prof["tasks"]) if "tasks" in prof else declared
    task_seeds = _task_seeds(f"{pw}.task_seeds", prof.get("task_seeds") or {}, tasks)
    variants = []
    raw_variants = _expect(f"{fw}.variants", _field(fw, fig, "variants"), list, "a list")
    for i, v in enumerate(raw_variants):
        vw = f"{fw}.variants[{i}]"
        _expect(vw, v, dict, "a mapping")
        algo = _expect(f"{vw}.algo", _field(vw, v, "algo"), str, "a string")
        if not is_algorithm(algo):
            try:
                get_algorithm(algo)
            except UsageError as exc:
                raise SpecError(f"{vw}.algo: {exc}") from None
        label = _expect(f"{vw}.label", _field(vw, v, "label"), str, "a string")
        own_overrides = _expect(f"{vw}.overrides", v.get("overrides") or {}, dict, "a mapping")
        overrides = {
            **_overrides(f"{where}: profiles.{profile}.overrides", algo, profile_overrides),
            **_overrides(f"{vw}.overrides", algo, own_overrides),
        }
        baseline = _overrides(
            f"{where}: profiles.{profile}.defaults",
            algo,
            {k: v for k, v in profile_defaults.items() if k in defaults_for(algo)},
        )
        try:
            check_keys(algo, {**baseline, **overrides})
        except UsageError as exc:
            raise SpecError(f"{vw}: {exc}") from None
        variants.append(Variant(algo, overrides, label, baseline))
    title = str(fig.get("title", name))
    reference = fig.get("reference")
    labels = [v.label for v in variants]
    if reference is not None and reference not in labels:
        raise SpecError(
            f"{fw}.reference: '{reference}' is not a variant's label (one of {', '.join(labels)})"
        )
    return Figure(
        name, title, metric, tasks, variants, seeds, steps, profile, reference, task_seeds, folder
    )


#: Keys a profile that ``extends`` another takes from it and may not set itself: they decide
#: its runs' configs, which it shares.
SHARED_PROFILE_KEYS = ("steps", "overrides", "defaults")


def _profile(where: str, profiles: dict[str, Any], name: str) -> tuple[dict[str, Any], str]:
    """Profile ``name`` with what it ``extends`` filled in, and its runs' experiment folder
    (the extended profile's: the two share runs)."""
    raw = _expect(f"{where}: profiles.{name}", profiles[name], dict, "a mapping")
    parent = raw.get("extends")
    if parent is None:
        return raw, name
    pw = f"{where}: profiles.{name}.extends"
    _expect(pw, parent, str, "a profile name")
    if parent not in profiles or parent == name:
        raise SpecError(f"{pw}: no other profile '{parent}'{closest(parent, list(profiles))}")
    base = _expect(f"{where}: profiles.{parent}", profiles[parent], dict, "a mapping")
    if "extends" in base:
        raise SpecError(f"{pw}: '{parent}' extends another profile itself (one level at most)")
    own = [k for k in SHARED_PROFILE_KEYS if k in raw]
    if own:
        raise SpecError(
            f"{where}: profiles.{name}: {', '.join(own)} come from '{parent}', which it extends"
        )
    return {**base, **{k: v for k, v in raw.items() if k != "extends"}}, parent


def _task_seeds(where: str, raw: Any, tasks: list[str]) -> dict[str, int]:
    """A figure profile's ``task_seeds``: seeds of named tasks of the figure."""
    _expect(where, raw, dict, "a mapping of task to seeds")
    out = {}
    for task, seeds in raw.items():
        try:
            name = resolve_task(str(task)).name
        except UsageError as exc:
            raise SpecError(f"{where}.{task}: {exc}") from None
        if name not in tasks:
            raise SpecError(f"{where}.{task}: not a task of the figure ({', '.join(tasks)})")
        _expect(f"{where}.{task}", seeds, int, "an integer")
        if not 1 <= seeds <= MAX_SEEDS:
            raise SpecError(f"{where}.{task}: seeds from 1 to {MAX_SEEDS}, got {seeds}")
        out[name] = seeds
    return out


def expand(figure: Figure, results: Path) -> list[tuple[dict[str, Any], Path]]:
    """Every run of the figure as (resolved config, run directory); a config's ``variant`` is
    its directory's name (a profile's ``defaults`` do not name it)."""
    out = []
    for v, a in figure.runs():
        cfg = resolve_config(
            v.algo, a.task, a.seed, figure.steps, v.settings, experiment=a.experiment
        )
        out.append(({**cfg, "variant": v.name}, a.path(results)))
    return out
