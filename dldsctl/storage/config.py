"""Run configuration: the keys, their defaults (Appendix C), typed `--set key=value`, and the
one check of a config that the command line, `run --from` and experiments.yaml share."""

from __future__ import annotations

from typing import Any

from dldsctl.env.metaworld import resolve_task
from dldsctl.errors import UsageError
from dldsctl.storage.address import SEED_LIMIT, check_name
from dldsctl.toolchain import compiler_available
from dldsctl.training.algos import (
    OPTION_KEYS,
    POLICY_OPTION_KEYS,
    algorithms,
    get_algorithm,
    is_algorithm,
    validate_options,
)
from dldsctl.training.keys import ORIGINAL, Key
from dldsctl.training.settings import BASE_KEYS

#: Keys every algorithm takes, with the paper's Appendix C values as defaults (declared by
#: the fields of training/settings.py's groups).
BASE_DEFAULTS: dict[str, Any] = {name: k.default for name, k in BASE_KEYS.items()}


#: Every declared key: the base keys, then the policy options.
DECLARATIONS: dict[str, Key] = {**BASE_KEYS, **OPTION_KEYS}


def inert_keys(cfg: dict[str, Any]) -> set[str]:
    """The keys of a config (or of overrides over the defaults) that change no number it
    gives, by their declarations (e.g. ``env`` always, the demo keys without demos)."""
    return {name for name, k in DECLARATIONS.items() if k.is_inert(cfg)}


#: What every config key means, one line each (``dldsctl list keys``; docs/store.md's table is
#: checked against it and the defaults by a test).
KEY_MEANINGS: dict[str, str] = {name: k.meaning for name, k in DECLARATIONS.items()}

#: Keys added after runs were first stored, with the value that reproduces those older runs
#: (a policy option only for the algorithms that take it).
ADDED_KEYS: dict[str, Any] = {
    name: k.before for name, k in DECLARATIONS.items() if k.before is not ORIGINAL
}


#: Keys that stored configs may hold and dldsctl no longer reads (runs are CPU-only now).
REMOVED_KEYS = ("device",)


def with_added_keys(stored: dict[str, Any]) -> dict[str, Any]:
    """A stored config.yaml, completed with the keys it predates (``ADDED_KEYS``) and without
    those dldsctl no longer reads (``REMOVED_KEYS``)."""
    algo = stored.get("algo")
    takes = defaults_for(algo) if is_algorithm(algo) else BASE_DEFAULTS
    added = {k: v for k, v in ADDED_KEYS.items() if k not in stored and k in takes}
    kept = {k: v for k, v in stored.items() if k not in REMOVED_KEYS}
    return {**kept, **added}


#: The largest env-step budget of one run (10,000 times the paper's; at today's rates a year of
#: one core): a larger one is a typo.
MAX_STEPS = 10**10


def parse_value(key: str, text: str, default: Any) -> Any:
    """Parse ``text`` as the type of ``default``; UsageError naming the key otherwise."""
    try:
        if isinstance(default, bool):
            low = text.strip().lower()
            if low in ("true", "1", "yes", "on"):
                return True
            if low in ("false", "0", "no", "off"):
                return False
            raise ValueError(text)
        if isinstance(default, int):
            return int(text)
        if isinstance(default, float):
            return float(text)
        if isinstance(default, list):
            items = [s for s in text.replace("[", "").replace("]", "").split(",") if s.strip()]
            return [int(s) for s in items]
    except ValueError:
        kind = (
            "a list of integers like 64,64" if isinstance(default, list) else type(default).__name__
        )
        raise UsageError(f"--set {key}={text}: expected {kind}") from None
    return text


def parse_overrides(pairs: list[str], defaults: dict[str, Any], algo: str) -> dict[str, Any]:
    """``["k=v", …]`` → typed overrides, checked against ``defaults`` (base + the algo's)."""
    out: dict[str, Any] = {}
    for pair in pairs:
        if "=" not in pair:
            raise UsageError(f"--set expects key=value, got '{pair}'")
        key, text = (s.strip() for s in pair.split("=", 1))
        if key not in defaults:
            if key in POLICY_OPTION_KEYS:
                raise UsageError(f"--set {key}: option does not apply to algorithm '{algo}'")
            raise UsageError(
                f"--set: unknown key '{key}'; valid keys: {', '.join(sorted(defaults))}"
            )
        out[key] = parse_value(key, text, defaults[key])
    return out


def format_value(value: Any) -> str:
    """How a value appears in a variant's directory name."""
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, list):
        return ",".join(str(v) for v in value)
    return f"{value:g}" if isinstance(value, float) else str(value)


def variant_name(algo: str, overrides: dict[str, Any], defaults: dict[str, Any]) -> str:
    """Algorithm followed by its non-default overrides, sorted: e.g. ``dlds_units=5``."""
    inert = inert_keys({**defaults, **overrides})
    parts = [algo] + [
        f"{k}={format_value(v)}"
        for k, v in sorted(overrides.items())
        if v != defaults.get(k) and k not in inert
    ]
    return "_".join(parts)


#: Budget of `dldsctl run` when --steps is not given: a few minutes on 2 cores.
DEFAULT_STEPS = 50_000


def defaults_for(algo: str) -> dict[str, Any]:
    """Every settable key of ``algo`` with its default: the base keys plus its policy options."""
    return {**BASE_DEFAULTS, **get_algorithm(algo).options}


#: Keys that say which run a config is (beside the training keys), with their types.
IDENTITY_KEYS: dict[str, type] = {
    "algo": str,
    "task": str,
    "task_requested": str,
    "seed": int,
    "total_steps": int,
    "experiment": str,
    "variant": str,
}


def variant_of(cfg: dict[str, Any]) -> str:
    """The variant name a config's own keys give (its non-default training keys, sorted)."""
    defaults = defaults_for(cfg["algo"])
    return variant_name(cfg["algo"], {k: cfg[k] for k in defaults if k in cfg}, defaults)


def resolve_config(
    algo: str,
    task: str,
    seed: int,
    steps: int,
    overrides: dict[str, Any],
    experiment: str = "default",
) -> dict[str, Any]:
    """The fully resolved run specification, as written to config.yaml (checked)."""
    t = resolve_task(task)
    defaults = defaults_for(algo)
    cfg: dict[str, Any] = {
        "algo": algo,
        "task": t.name,
        "task_requested": t.requested,
        "seed": seed,
        "total_steps": steps,
        "experiment": experiment,
        "variant": variant_name(algo, overrides, defaults),
        **defaults,
        **overrides,
    }
    return check_config(cfg)


def check_config(cfg: Any, where: str = "", rebuild_variant: bool = False) -> dict[str, Any]:
    """Every check of a run configuration, in one place for the command line, ``run --from``,
    experiments.yaml and checkpoints: the keys, their types and their ranges.

    ``rebuild_variant`` replaces a stored ``variant`` by the one the config's keys give, so
    that a config file cannot name its own directory. Returns ``cfg``; raises UsageError
    (prefixed by ``where``) naming the first bad key.
    """

    def fail(message: str) -> UsageError:
        return UsageError(f"{where}{message}")

    if not isinstance(cfg, dict):
        raise fail(f"a run configuration must be a mapping, got {type(cfg).__name__}")
    algo = cfg.get("algo")
    if not is_algorithm(algo):
        try:
            get_algorithm(str(algo))
        except UsageError as exc:
            raise fail(str(exc)) from None
    defaults = defaults_for(algo)
    expected = {**IDENTITY_KEYS, **{k: type(v) for k, v in defaults.items()}}
    for key in cfg:
        if key not in expected:
            raise fail(f"unknown key '{key}' for algorithm '{algo}'")
    for key, kind in expected.items():
        if key not in cfg:
            raise fail(f"missing key '{key}'")
        if not _has_type(cfg[key], kind):
            raise fail(f"{key} must be {_KIND_NAMES.get(kind, kind.__name__)}, got {cfg[key]!r}")
    if rebuild_variant:
        cfg["variant"] = variant_of(cfg)
    try:
        if resolve_task(cfg["task"]).name != cfg["task"]:
            raise fail(f"task must be a Metaworld 3 name, got '{cfg['task']}'")
        check_name(cfg["experiment"], "experiment")
        check_name(cfg["variant"], "variant")
        for key, low in (("seed", 0), ("total_steps", 1)):
            if cfg[key] < low:
                raise fail(f"{key} must be at least {low}, got {cfg[key]}")
        if cfg["seed"] >= SEED_LIMIT:
            raise fail(f"seed must be below 2³² = {SEED_LIMIT}, got {cfg['seed']}")
        if cfg["total_steps"] > MAX_STEPS:
            raise fail(f"total_steps must be at most {MAX_STEPS:,} a run, got {cfg['total_steps']}")
        _check_ranges(cfg)
        validate_options(cfg)
    except UsageError as exc:
        if where and str(exc).startswith(where):
            raise
        raise fail(str(exc)) from None
    if cfg["compile"] and not compiler_available():
        raise fail(
            "compile=true needs a C++ compiler (g++ or c++) on PATH and Python's C headers "
            "(Python.h) for torch.compile"
        )
    return cfg


_KIND_NAMES = {
    bool: "true or false",
    int: "an integer",
    float: "a number",
    str: "a string",
    list: "a list of integers like 64,64",
}


def _has_type(value: Any, kind: type) -> bool:
    if kind is bool:
        return isinstance(value, bool)
    if isinstance(value, bool):
        return False
    if kind is float:
        return isinstance(value, int | float)
    if kind is list:
        return isinstance(value, list) and all(
            isinstance(v, int) and not isinstance(v, bool) for v in value
        )
    return isinstance(value, kind)


def check_keys(algo: str, keys: dict[str, Any]) -> None:
    """The range checks of ``check_config`` for ``algo`` run with ``keys`` over its defaults,
    where no run is named yet (a figure's variant); UsageError naming the key."""
    cfg = {**defaults_for(algo), **keys}
    _check_ranges(cfg)
    validate_options(cfg)


def _check_ranges(cfg: dict[str, Any]) -> None:
    """Each base key's declared range or choices, then the bounds between keys; UsageError
    naming the key."""
    for name, declaration in BASE_KEYS.items():
        if problem := declaration.problem(cfg[name]):
            raise UsageError(problem)
    one_round = cfg["num_envs"] * cfg["episode_length"]
    if cfg["batch_size"] < one_round:
        raise UsageError(
            f"batch_size {cfg['batch_size']} is below one round of num_envs × episode_length = "
            f"{one_round} env steps (an iteration collects whole episodes of every env)"
        )
    if cfg["demo_file"] and cfg["demos"] < 1:
        raise UsageError("demo_file needs demos of at least 1 (the file's episodes)")


def key_table() -> list[tuple[str, str, str, str]]:
    """Every config key: (key, default, the algorithms that take it, meaning); a policy option
    whose default differs between algorithms lists each algorithm's."""
    rows = [(k, format_value(v), "all", KEY_MEANINGS[k]) for k, v in BASE_DEFAULTS.items()]
    options: dict[str, dict[str, Any]] = {}
    meanings = dict(KEY_MEANINGS)
    for name, algorithm in algorithms().items():
        for key, value in algorithm.options.items():
            options.setdefault(key, {})[name] = value
        meanings = {**algorithm.meanings, **meanings}
    for key, by_algo in options.items():
        defaults = {format_value(v) for v in by_algo.values()}
        if len(defaults) == 1:
            default = defaults.pop()
        else:
            default = ", ".join(f"{format_value(v)} ({a})" for a, v in by_algo.items())
        rows.append((key, default, ", ".join(by_algo), meanings.get(key, "")))
    return rows


def resolve_seeds(
    algo: str,
    task: str,
    seeds: list[int],
    steps: int | None,
    pairs: list[str],
    experiment: str = "default",
    demo_overrides: dict[str, Any] | None = None,
) -> list[dict[str, Any]]:
    """The configs of ``dldsctl run --algo A --task T``: one per seed, ``--set`` pairs parsed
    and every key checked (``steps`` None: ``DEFAULT_STEPS``); ``demo_overrides``: the demos
    and demo_file keys of ``run --demos FILE``."""
    defaults = defaults_for(algo)
    overrides = parse_overrides(pairs, defaults, algo)
    if "demo_file" in overrides:
        raise UsageError("demo_file is set by `run --demos FILE`, not by --set")
    if "demos" in overrides and overrides["demos"] < 1:
        raise UsageError(
            f"--set demos={overrides['demos']}: demos must be at least 1 (leave the key out to "
            "train without demonstrations)"
        )
    overrides.update(demo_overrides or {})
    budget = steps if steps is not None else DEFAULT_STEPS
    return [resolve_config(algo, task, s, budget, overrides, experiment) for s in seeds]


def from_stored(stored: dict[str, Any], where: str, steps: int | None) -> dict[str, Any]:
    """The config of ``run --from``: a stored config.yaml (already read), with the budget
    ``steps`` if given, checked like any other and with its variant rebuilt from its keys."""
    cfg = dict(stored)
    if steps is not None:
        cfg["total_steps"] = steps
    return check_config(cfg, where, rebuild_variant=True)
