"""The errors of dldsctl: UsageError (one line and exit code 2 at the CLI), DivergedError,
Interrupted (Ctrl-C, exit code 130), and a "did you mean" helper for names."""

from __future__ import annotations

import difflib
from typing import Any


class UsageError(Exception):
    """Bad input from the user: printed as one line on stderr, exit code 2, no traceback."""


class DivergedError(RuntimeError):
    """Training produced a non-finite loss, parameter or action: the run stops before MuJoCo
    or the checkpoint sees it (its error.log says where)."""


class Interrupted(Exception):
    """Ctrl-C stopped the runs; ``outcomes`` (the executor's) says where each one stands."""

    def __init__(self, outcomes: list[Any]) -> None:
        super().__init__("interrupted")
        self.outcomes = outcomes


def closest(name: str, choices: list[str], n: int = 3) -> str:
    """A 'did you mean …' suffix naming the choices closest to ``name``."""
    near = difflib.get_close_matches(name, choices, n=n, cutoff=0.4)
    return f" (did you mean {', '.join(near)}?)" if near else ""


#: How the dynamic loader says that a library does not fit the memory (a `ulimit -v`).
_NO_MEMORY_SIGNS = ("failed to map segment", "cannot allocate memory", "Cannot allocate memory")


def library_memory_message(error: str) -> str | None:
    """One line for an ImportError's text that says a library did not fit the memory, or None
    for any other."""
    if not any(sign in error for sign in _NO_MEMORY_SIGNS):
        return None
    first = error.strip().splitlines()[0] if error.strip() else error
    return f"out of memory while loading a library ({first}); is memory limited?"
