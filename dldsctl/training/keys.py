"""A config key's one declaration: default, type, range or choices, meaning, the value runs
stored before the key read as, and when it changes no number (so names no run).

Training's settings (``training/settings.py``) declare their keys as dataclass fields with
``key(...)``; the policy options are declared in ``training/algos.py``. The checks of
``storage/config.py``, ``dldsctl list keys``, docs/store.md's table and the reading of old runs
all come from these declarations.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

#: ``Key.before`` of a key that stored runs have had from the start.
ORIGINAL = object()

Inertness = Callable[[Mapping[str, Any]], bool]


def always(cfg: Mapping[str, Any]) -> bool:
    """Inert in every config: the key changes how a run is computed, never a number."""
    return True


def without_demos(cfg: Mapping[str, Any]) -> bool:
    """Inert in a run from scratch: the key acts only in a demo-seeded run."""
    return not cfg.get("demos")


@dataclass(frozen=True)
class Key:
    """One config key. ``at_least``/``above``/``at_most`` bound a number (``above``: strictly);
    ``choices`` a string; ``check`` says what is wrong with a value the bounds cannot state.
    ``inert`` says, of a whole config, whether the key changes no number there: then it
    neither names a run nor tells two runs apart. ``off`` (a policy option's): the value an
    algorithm that does not take the option reads it as (k = 1 for ``rollout``)."""

    default: Any
    meaning: str
    choices: tuple[str, ...] = ()
    at_least: float | None = None
    above: float | None = None
    at_most: float | None = None
    check: Callable[[Any], str | None] | None = None
    before: Any = ORIGINAL
    inert: Inertness | None = None
    off: Any = None
    name: str = ""

    @property
    def kind(self) -> type:
        """The value's type: bool, int, float, str or list (of integers)."""
        return type(self.default)

    def named(self, name: str) -> Key:
        return dataclasses.replace(self, name=name)

    def problem(self, value: Any) -> str | None:
        """What is wrong with a value of the right type, in one line; None if nothing."""
        name = self.name
        if self.choices and value not in self.choices:
            return f"{name} must be one of {', '.join(self.choices)}, got {value}"
        if self.check is not None and (message := self.check(value)):
            return f"{name} {message}"
        if self.kind not in (int, float):
            return None
        finite = math.isfinite(value)
        low, high = self.above if self.above is not None else self.at_least, self.at_most
        below = low is not None and (value <= low if self.above is not None else value < low)
        if not finite or below or (high is not None and value > high):
            return f"{name} {self._range()}, got {value}"
        return None

    def _range(self) -> str:
        low = self.above if self.above is not None else self.at_least
        if low is not None and self.at_most is not None:
            opening = "(" if self.above is not None else "["
            return f"must be in {opening}{_number(low)}, {_number(self.at_most)}]"
        if self.above == 0:
            return "must be a positive number"
        if self.at_least == 0:
            return "must be a non-negative number" if self.kind is float else "must be non-negative"
        if low is not None:
            return f"must be at least {_number(low)}"
        if self.at_most is not None:
            return f"must be at most {_number(self.at_most)}"
        return "must be a finite number"

    def is_inert(self, cfg: Mapping[str, Any]) -> bool:
        return self.inert is not None and self.inert(cfg)


def _number(value: float) -> str:
    return f"{int(value):,}" if float(value).is_integer() else f"{value:g}"


def key(default: Any, meaning: str, **declared: Any) -> Any:
    """A settings dataclass field that declares a config key (``Key`` says what each part
    means); the field's name is the key's."""
    declaration = Key(default, meaning, **declared)
    if isinstance(default, list):
        return dataclasses.field(
            default_factory=lambda: list(default), metadata={"key": declaration}
        )
    return dataclasses.field(default=default, metadata={"key": declaration})


def declared_keys(*groups: type) -> dict[str, Key]:
    """The keys the settings dataclasses ``groups`` declare, in their order."""
    return {
        f.name: f.metadata["key"].named(f.name)
        for group in groups
        for f in dataclasses.fields(group)
        if "key" in f.metadata
    }


def settings_of(group: type, cfg: Mapping[str, Any]) -> Any:
    """The settings dataclass ``group`` holding ``cfg``'s values of its keys."""
    return group(**{f.name: cfg[f.name] for f in dataclasses.fields(group)})
