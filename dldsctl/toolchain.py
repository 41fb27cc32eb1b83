"""Whether this machine can build torch.compile's CPU kernels (no torch import needed)."""

from __future__ import annotations

import shutil
import sysconfig
from pathlib import Path


def compiler_available() -> bool:
    """Whether torch.compile's CPU backend (inductor) can build its kernels here: a C++
    compiler on PATH and Python's C headers (its C++ wrapper includes Python.h)."""
    headers = Path(sysconfig.get_paths()["include"]) / "Python.h"
    return any(shutil.which(name) for name in ("g++", "c++")) and headers.exists()
