"""torch.compile of the PPO minibatch loss (config key ``compile``).

A minibatch step of these tiny networks costs per tensor operation, not per number: about 320
eager operations (forward and backward), some 10 µs each on one core, so the update rather than
the env limits a k-step policy's throughput. Compiled, the loss and its backward become two
fused C++ kernels and a step takes under half the time. The price is a compile in every run
process (tens of seconds on a cold cache, a few with inductor's on-disk cache warm) and float
rounding that differs from eager mode, which is why it is a config key, off by default: the
committed results are eager runs.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable

import torch

from dldsctl.ppo import minibatch_loss


def compiler_available() -> bool:
    """Whether torch.compile's CPU backend (inductor) finds a C++ compiler."""
    return any(shutil.which(name) for name in ("g++", "c++"))


def compiled_minibatch_loss() -> Callable:
    """``minibatch_loss`` compiled for fixed shapes, with inductor's C++ wrapper (the Python
    wrapper around the kernels costs more than the kernels at these sizes)."""
    import torch._inductor.config as inductor_config

    inductor_config.cpp_wrapper = True
    return torch.compile(minibatch_loss, dynamic=False)
