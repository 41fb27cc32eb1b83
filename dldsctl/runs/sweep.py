"""A grid of settings as ordinary runs: ``--grid key=v1,v2`` (repeatable) expands into the
Cartesian product of the values, each combination a list of ``--set`` pairs, so that every
cell is a plain variant (skipped when finished, resumed when partial, locked, costed in a dry
run and run on dask as any other)."""

from __future__ import annotations

import itertools

from dldsctl.errors import UsageError

#: The most runs one sweep may make (a typo in a grid should not queue a month of runs).
MAX_CELLS = 1000


def split_values(text: str) -> list[str]:
    """``v1,v2,…`` split at the commas outside brackets: ``[64,64],[32,32]`` is two lists."""
    values, depth, start = [], 0, 0
    for i, char in enumerate(text):
        if char == "[":
            depth += 1
        elif char == "]":
            depth -= 1
        elif char == "," and depth == 0:
            values.append(text[start:i])
            start = i + 1
    values.append(text[start:])
    return [v.strip() for v in values]


def grid_pairs(grid: list[str], fixed: list[str]) -> list[list[str]]:
    """Every combination of the ``grid`` axes as ``--set`` pairs, in the order the axes and
    their values are given; UsageError for a malformed axis, a key given twice (in two axes,
    or in an axis and ``fixed``), an empty value or too many cells."""
    axes: list[tuple[str, list[str]]] = []
    fixed_keys = {pair.split("=", 1)[0].strip() for pair in fixed if "=" in pair}
    for axis in grid:
        if "=" not in axis:
            raise UsageError(f"--grid expects key=v1,v2,…, got '{axis}'")
        key, text = (part.strip() for part in axis.split("=", 1))
        values = split_values(text)
        if not key or any(not v for v in values):
            raise UsageError(f"--grid {axis}: a key and values separated by commas")
        if key in fixed_keys or key in (k for k, _ in axes):
            raise UsageError(f"--grid {axis}: '{key}' is given twice (--set or another --grid)")
        if len(set(values)) != len(values):
            raise UsageError(f"--grid {axis}: a value is given twice")
        axes.append((key, values))
    cells = 1
    for _, values in axes:
        cells *= len(values)
    if cells > MAX_CELLS:
        raise UsageError(f"--grid: {cells} combinations; at most {MAX_CELLS}")
    keys = [k for k, _ in axes]
    return [
        [f"{k}={v}" for k, v in zip(keys, combo, strict=True)]
        for combo in itertools.product(*(values for _, values in axes))
    ]
