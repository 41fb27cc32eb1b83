"""checkpoint.pt: a run's resumable state as tensors and plain containers, never code.

A checkpoint is written with ``torch.save`` and read with ``torch.load(weights_only=True)``:
torch's restricted unpickler rebuilds tensors, numbers, strings, lists and dicts and refuses
every other global, so a checkpoint from somebody else's results store cannot run code here.
Checkpoints written before this format held the observation normaliser as NumPy arrays;
``convert`` rewrites them once (an explicit command, ``dldsctl convert-checkpoint``), reading
them with NumPy's array constructors as the only extra globals, so converting runs no code
either.
"""

from __future__ import annotations

import io
import pickle
import warnings
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dldsctl.errors import UsageError
from dldsctl.files import write_atomic
from dldsctl.storage.config import with_added_keys
from dldsctl.storage.config_file import differing_keys
from dldsctl.storage.run_directory import RunDirectory

FILE = RunDirectory.CHECKPOINT
#: What a checkpoint holds, with the type each entry must have.
FIELDS: dict[str, type | tuple[type, ...]] = {
    "policy": dict,
    "optimizer": dict,
    "norm": (dict, type(None)),
    "torch_rng": torch.Tensor,
    "generator": torch.Tensor,
    "iteration": int,
    "episodes": int,
    "wall_time": float,
    "config": dict,
}
#: Entries a checkpoint may lack (written before they were added), with the types they may have.
OPTIONAL_FIELDS: dict[str, type | tuple[type, ...]] = {
    "reference": (dict, type(None)),  # a demo-seeded run's reference policy (demo_anchor)
}
#: The only globals the conversion of an old checkpoint admits: NumPy float arrays.
_NUMPY_ARRAY_GLOBALS = [
    (getattr(np, "_core", None) or np.core).multiarray._reconstruct,
    np.ndarray,
    np.dtype,
    np.dtypes.Float64DType,
]


class CheckpointError(UsageError):
    """A checkpoint that cannot be used: one line naming the file."""


def save(directory: Path, state: dict[str, Any], path: Path | None = None) -> None:
    """Write ``state`` atomically to ``directory/checkpoint.pt`` (or to ``path``: a kept
    checkpoint of the run)."""
    path = path if path is not None else directory / FILE
    _check_fields(path, state)
    buf = io.BytesIO()
    torch.save(state, buf)
    write_atomic(path, buf.getvalue())


def load(
    directory: Path, cfg: dict[str, Any] | None = None, path: Path | None = None
) -> dict[str, Any] | None:
    """The checkpoint of a run directory (None when it has none), read without running code;
    ``path``: another checkpoint file of the run (a kept one) instead of checkpoint.pt.

    Refused (CheckpointError, one line): a file whose zip records fail their CRC (flipped
    bytes), a negative iteration or episode count, and, given the run's config ``cfg``, a
    checkpoint of another run (another task, algorithm or training key); anything but a plain
    file at its path (a directory, a FIFO, a device: a run whose checkpoint is not one is not
    a run without one); weights or a normaliser that are not finite."""
    path = path if path is not None else directory / FILE
    if not path.is_file():
        if path.is_symlink() or path.exists():
            raise CheckpointError(f"{path}: not a plain file; move it away to start the run over")
        return None
    _check_integrity(path)
    try:
        with warnings.catch_warnings():  # torch's own about a raw pickle: the error says it
            warnings.simplefilter("ignore")
            state = torch.load(path, weights_only=True, map_location="cpu")
    except pickle.UnpicklingError as exc:
        unsafe = _unsafe_globals(path)
        if unsafe is None:
            raise CheckpointError(f"{path}: cannot be read (damaged or not a checkpoint)") from None
        if unsafe and unsafe <= _OLD_FORMAT_GLOBALS:
            raise CheckpointError(
                f"{path}: written by an older dldsctl (NumPy arrays inside); convert it once "
                f"with: dldsctl convert-checkpoint {directory}"
            ) from None
        named = ", ".join(sorted(unsafe)) if unsafe else _first_line(exc)
        raise CheckpointError(
            f"{path}: refused: it holds objects other than tensors and plain containers ({named})"
        ) from None
    except Exception as exc:  # noqa: BLE001 - truncated, not a zip, not torch's format
        raise CheckpointError(
            f"{path}: cannot be read ({type(exc).__name__}: {_first_line(exc)})"
        ) from None
    _check_fields(path, state)
    for key in ("iteration", "episodes"):
        if state[key] < 0:
            raise CheckpointError(f"{path}: '{key}' is negative ({state[key]}); damaged")
    for key in ("policy", "norm"):
        if not all_finite(state[key]):
            raise CheckpointError(f"{path}: its {key} holds NaN or infinite values; refused")
    if cfg is not None:
        _check_same_run(path, state["config"], cfg)
    return state


def all_finite(value: Any) -> bool:
    """Whether every tensor and float inside ``value`` (dicts, lists) is finite."""
    if isinstance(value, torch.Tensor):
        return not value.is_floating_point() or bool(torch.isfinite(value).all())
    if isinstance(value, float):
        return bool(np.isfinite(value))
    if isinstance(value, dict):
        return all(all_finite(v) for v in value.values())
    if isinstance(value, list | tuple):
        return all(all_finite(v) for v in value)
    return True


#: Config keys that name a run's folder rather than what it computes.
_NAMING_KEYS = {"experiment", "variant"}


def _check_same_run(path: Path, stored: Any, cfg: dict[str, Any]) -> None:
    """A checkpoint's config against the run's: the same run, or CheckpointError."""
    if not isinstance(stored, dict):
        raise CheckpointError(f"{path}: its config is not a mapping; damaged")
    differ = [k for k in differing_keys(with_added_keys(stored), cfg) if k not in _NAMING_KEYS]
    if differ:
        shown = ", ".join(f"{k} {stored.get(k)!r}" for k in differ[:3])
        raise CheckpointError(
            f"{path}: a checkpoint of another run ({shown}; this run's config.yaml says "
            f"otherwise); move it away to start the run over"
        )


def _check_integrity(path: Path) -> None:
    """Every record of the checkpoint's zip against its CRC (torch.load does not check)."""
    try:
        with zipfile.ZipFile(path) as archive:
            bad = archive.testzip()
    except (zipfile.BadZipFile, OSError, EOFError, ValueError):
        return  # not a zip: torch.load names what it is
    if bad is not None:
        raise CheckpointError(f"{path}: damaged (record {bad} fails its CRC check)")


def find(paths: list[Path]) -> list[Path]:
    """The run directories with a checkpoint: each path itself, or those below it."""
    found = []
    for path in paths:
        if not path.exists():
            raise UsageError(f"{path}: no such file or directory")
        if (path / FILE).is_file():
            found.append(path)
        else:
            found += sorted(p.parent for p in path.rglob(FILE))
    if not found:
        raise UsageError(f"no {FILE} under {', '.join(map(str, paths))}")
    return found


def convert(directory: Path) -> bool:
    """Rewrite an old-format checkpoint in the tensor format; False when it already is one.

    The old file is read with NumPy's array constructors as the only globals beyond torch's
    own, so a checkpoint that holds anything else is refused as ``load`` refuses it.
    """
    path = directory / FILE
    if not path.is_file():
        raise CheckpointError(f"{directory}: no {FILE} to convert")
    try:
        load(directory)
        return False
    except CheckpointError:
        unsafe = _unsafe_globals(path)
        if not unsafe or not unsafe <= _OLD_FORMAT_GLOBALS:
            raise  # damaged, not a checkpoint, or holding other objects: refused as load says
    with torch.serialization.safe_globals(_NUMPY_ARRAY_GLOBALS):
        try:
            state = torch.load(path, weights_only=True, map_location="cpu")
        except Exception as exc:  # noqa: BLE001 - anything beyond float arrays
            raise CheckpointError(
                f"{path}: refused: not an older dldsctl checkpoint ({_first_line(exc)})"
            ) from None
    norm = state.get("norm")
    if isinstance(norm, dict):
        state["norm"] = {
            "mean": _as_tensor(path, norm.get("mean")),
            "var": _as_tensor(path, norm.get("var")),
            "count": float(norm.get("count", 0.0)),
        }
    save(directory, state)
    return True


def _as_tensor(path: Path, array: Any) -> torch.Tensor:
    if not isinstance(array, np.ndarray) or array.dtype != np.float64:
        raise CheckpointError(f"{path}: the normaliser holds no float64 array; refused")
    return torch.from_numpy(array.copy())


#: The globals of an older dldsctl checkpoint (NumPy 1 and 2 spell the first differently).
_OLD_FORMAT_GLOBALS = {f"{g.__module__}.{g.__qualname__}" for g in _NUMPY_ARRAY_GLOBALS} | {
    "numpy.core.multiarray._reconstruct",
    "numpy._core.multiarray._reconstruct",
}


def _unsafe_globals(path: Path) -> set[str] | None:
    """The globals a checkpoint names beyond torch's safe ones (read from the pickle's
    opcodes, nothing executed); None when the file is not a readable torch checkpoint."""
    try:
        return set(torch.serialization.get_unsafe_globals_in_checkpoint(path))
    except Exception:  # noqa: BLE001 - not a readable checkpoint at all
        return None


def _check_fields(path: Path, state: Any) -> None:
    if not isinstance(state, dict):
        raise CheckpointError(f"{path}: not a dldsctl checkpoint (no mapping inside)")
    for key, kind in {**FIELDS, **OPTIONAL_FIELDS}.items():
        if key not in state:
            if key in OPTIONAL_FIELDS:
                continue
            raise CheckpointError(f"{path}: not a dldsctl checkpoint (no '{key}')")
        value = state[key]
        if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
            raise CheckpointError(f"{path}: '{key}' has the wrong type ({type(value).__name__})")


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0][:200] if text else type(exc).__name__
