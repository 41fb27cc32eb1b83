"""The algorithm registry: name → policy family, its fixed arguments and the policy options
it accepts; the built-in algorithms and those installed packages add (plugins).

Adding an algorithm is one entry here (plus, for a new family, a module under ``policies/``
whose class builds itself with ``from_settings``). A family is named by its module and class and
imported when a policy is built: checking a config's names and options needs no torch.

A plugin is an installed package with an entry point in the group ``dldsctl.algorithms``
whose name is the algorithm's and whose object is an ``Algorithm`` (docs/extending.md); its
family is named by its full "package.module:Class". A plugin that fails to load, or whose name
is a built-in's, is answered in one line when it is asked for; everything else works.
"""

from __future__ import annotations

import contextlib
import functools
import importlib
import io
import sys
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from typing import TYPE_CHECKING, Any

from dldsctl.errors import UsageError, closest
from dldsctl.training.keys import Key

if TYPE_CHECKING:
    from dldsctl.training.policies.base import KStepPolicy, PolicySettings

#: The policy families, as "module:class" under dldsctl.training.policies.
GAUSSIAN_MLP = "gaussian:GaussianMLPPolicy"
DLDS = "dlds:DLDSPolicy"
NDP = "ndp:NDPPolicy"


def _coherent_noise_unsplit(cfg: Any) -> bool:
    """init_noise changes nothing without a shared offset (k = 1 or independent exploration)
    or with demos (they set the noise)."""
    one_action = option_value(cfg, "rollout") == 1
    return one_action or option_value(cfg, "exploration") != "coherent" or bool(cfg.get("demos"))


#: The policy options, each declared once; an algorithm's ``options`` say which it takes and
#: its defaults (the defaults here give their types).
OPTION_KEYS: dict[str, Key] = {
    name: declaration.named(name)
    for name, declaration in {
        "rollout": Key(5, "k, the actions one decision applies", off=1),
        # noise of a k-step decision's actions: "independent" per action number (a diagonal
        # Gaussian, as the paper states), or "coherent", one offset per action number shared
        # by the decision's k steps on top of per-step noise
        "exploration": Key(
            "coherent",
            "coherent: one noise offset per decision shared by its k steps; independent",
            choices=("independent", "coherent"),
            before="independent",
            off="independent",
        ),
        # how coherent noise starts: "split", at the same marginal std per action number as
        # every other policy, exp(init_log_std), its variance half per-step and half shared;
        # or "per-step", per-step scale exp(init_log_std) and a shared scale of 1 on top
        "init_noise": Key(
            "split",
            "split: coherent noise starts at init_log_std's std, half of it shared; per-step",
            choices=("split", "per-step"),
            before="per-step",
            inert=_coherent_noise_unsplit,
            off="split",
        ),
        "units": Key(3, "n, the global dLDS units (unit j = ⌊t/T · n⌋, Eq. 15)"),
        "residual": Key(True, "whether the policy adds a learned per-step residual"),
        "dt": Key(1.0, "Euler step of the LDS integration (Eq. 18-19)", above=0),
    }.items()
}
#: Every policy option any algorithm accepts (for "does not apply to …" messages).
POLICY_OPTION_KEYS = tuple(OPTION_KEYS)


def option_value(cfg: Any, name: str, taken: Any = None) -> Any:
    """The value of the policy option ``name`` in ``cfg``, or its declaration's ``off`` where
    the algorithm does not take it (``taken``: the algorithm's options; default: the keys of
    ``cfg``, as a resolved config holds exactly those)."""
    present = name in (cfg if taken is None else taken)
    return cfg[name] if present else OPTION_KEYS[name].off


def option_defaults(*names: str) -> dict[str, Any]:
    """The declared defaults of the policy options ``names`` (an algorithm's ``options``)."""
    return {name: OPTION_KEYS[name].default for name in names}


@dataclass(frozen=True)
class Algorithm:
    """An algorithm: its policy family, the fixed arguments it gives the family, and the
    policy options (config keys beyond the base ones) with their defaults."""

    name: str
    summary: str
    # "module:class" under dldsctl.training.policies, or a plugin's "package.module:Class"
    family_name: str
    options: dict[str, Any] = field(default_factory=dict)
    fixed: dict[str, Any] = field(default_factory=dict)
    #: one line per option that is not a built-in key (``dldsctl list keys``)
    meanings: dict[str, str] = field(default_factory=dict)
    #: the package it comes from (set for plugins when they load)
    source: str = "dldsctl"

    @property
    def family(self) -> type[KStepPolicy]:
        """The policy class (imported on first use)."""
        module, cls = self.family_name.split(":")
        if "." not in module:
            module = f"dldsctl.training.policies.{module}"
        return getattr(importlib.import_module(module), cls)

    def build(self, settings: PolicySettings) -> KStepPolicy:
        """The policy of a run's settings."""
        return self.family.from_settings(settings, **self.fixed)


#: Options of every k-step algorithm (k > 1 by default).
K_STEP_OPTIONS = option_defaults("rollout", "exploration", "init_noise")
LDS_OPTIONS = {**K_STEP_OPTIONS, **option_defaults("units", "residual", "dt")}

REGISTRY: dict[str, Algorithm] = {
    a.name: a
    for a in [
        Algorithm(
            "ppo",
            "PPO with a diagonal Gaussian MLP over the 4-d action (k = 1)",
            GAUSSIAN_MLP,
        ),
        Algorithm(
            "ppo-multi",
            "multi-action PPO: one decision outputs k × 4 actions (§5)",
            GAUSSIAN_MLP,
            K_STEP_OPTIONS,
        ),
        Algorithm(
            "dlds",
            "deep sequenced dLDS policy: n global units, goals + residual (§4)",
            DLDS,
            LDS_OPTIONS,
        ),
        Algorithm(
            "dlds-nores",
            "dLDS without the residual (ablation §5.2.3)",
            DLDS,
            {**LDS_OPTIONS, "residual": False},
        ),
        Algorithm(
            "olds",
            "O-LDS: the network outputs Q and Λ at every decision (§5.2.1)",
            DLDS,
            LDS_OPTIONS,
            {"per_decision_lds": True},
        ),
        Algorithm(
            "ndp",
            "Neural Dynamic Policy: a DMP per decision (Bahl et al. 2020)",
            NDP,
            {**K_STEP_OPTIONS, "residual": False},
        ),
        Algorithm(
            "ndp-res",
            "NDP with a learned per-step residual (§5)",
            NDP,
            {**K_STEP_OPTIONS, "residual": True},
        ),
    ]
}


#: The entry-point group of algorithm plugins.
PLUGIN_GROUP = "dldsctl.algorithms"


@functools.cache
def plugins() -> tuple[dict[str, Algorithm], dict[str, str]]:
    """The installed plugins: (algorithms by name, a one-line reason per plugin that cannot
    be used), found once per process."""
    found: dict[str, Algorithm] = {}
    broken: dict[str, str] = {}
    for point in entry_points(group=PLUGIN_GROUP):
        package = point.dist.name if point.dist is not None else point.value.split(":")[0]
        where = f"plugin '{point.name}' (package {package}, {point.value})"
        if point.name in REGISTRY:
            broken[point.name] = f"{where} clashes with the built-in algorithm '{point.name}'"
            continue
        try:
            algorithm = _load_quietly(point)
        except (Exception, SystemExit) as exc:  # noqa: BLE001 - someone else's import
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
            broken[point.name] = f"{where} fails to load: {type(exc).__name__}: {first}"
            continue
        if not isinstance(algorithm, Algorithm) or algorithm.name != point.name:
            broken[point.name] = f"{where} is not an Algorithm named '{point.name}'"
            continue
        found[point.name] = Algorithm(**{**algorithm.__dict__, "source": package})
    return found, broken


def _load_quietly(point: Any) -> Any:
    """``point.load()`` as a library import should run: with no command-line arguments to
    parse (dldsctl's are not the plugin's) and its prints kept off dldsctl's output. A
    ``sys.exit`` at import is a SystemExit, which the caller contains with the rest."""
    saved = sys.argv
    sys.argv = saved[:1]
    try:
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            return point.load()
    finally:
        sys.argv = saved


def algorithms() -> dict[str, Algorithm]:
    """Every usable algorithm: the built-in ones, then the plugins'."""
    return {**REGISTRY, **plugins()[0]}


def get_algorithm(name: str) -> Algorithm:
    """The algorithm ``name``; UsageError (one line) for an unknown name or a broken plugin."""
    usable = algorithms()
    if name in usable:
        return usable[name]
    broken = plugins()[1]
    if name in broken:
        raise UsageError(broken[name])
    raise UsageError(f"unknown algorithm '{name}'{closest(name, list(usable))}")


def is_algorithm(name: Any) -> bool:
    """Whether ``name`` names a usable algorithm."""
    return isinstance(name, str) and name in algorithms()


def validate_options(cfg: dict[str, Any]) -> None:
    """The checks of the policy options a config holds (their declarations, then the bounds
    that depend on the episode length); UsageError naming the key."""
    for name, declaration in OPTION_KEYS.items():
        if name in cfg and (problem := declaration.problem(cfg[name])):
            raise UsageError(problem)
    length = cfg["episode_length"]
    if "rollout" in cfg and not 1 <= cfg["rollout"] <= length:
        raise UsageError(
            f"rollout must be between 1 and the episode length {length}, got {cfg['rollout']}"
        )
    if "units" in cfg and not 1 <= cfg["units"] <= length:
        raise UsageError(
            f"units must be between 1 and the episode length {length} (one segment a step at "
            f"most), got {cfg['units']}"
        )
