"""Exported policies: a stored run's trained policy as a TorchScript module that needs torch
alone (``dldsctl export``).

The module maps raw observations (B, 39) and the episode step of each (B,) to the decision's
k mean actions (B, k, 4), the observation normaliser baked in: the numbers that ``dldsctl
evaluate`` acts with (clip them to [−1, 1] before ``env.step``, as dldsctl does). Its buffers
``rollout`` (k) and ``episode_length`` say how often to call it.
"""

from __future__ import annotations

import io
import warnings
from pathlib import Path

import torch
from torch import Tensor, nn

from dldsctl.env.metaworld import HAND, OBS_DIM
from dldsctl.errors import UsageError
from dldsctl.files import write_atomic
from dldsctl.storage.trained import load_trained
from dldsctl.training.policies.base import KStepPolicy
from dldsctl.training.sampler import RunningNorm
from dldsctl.training.settings import RunSettings


class MeanActions(nn.Module):
    """Raw observation and step → the policy's mean actions, normalised as in training
    (``RunningNorm``: (x − mean) / √(var + 1e-8), clipped to ±10, in float64, then float32)."""

    def __init__(self, policy: KStepPolicy, norm: RunningNorm | None, episode_length: int) -> None:
        super().__init__()
        self.policy = policy
        self.register_buffer("rollout", torch.tensor(policy.rollout))
        self.register_buffer("episode_length", torch.tensor(episode_length))
        self.normalise = norm is not None
        mean = torch.from_numpy(norm.mean.copy()) if norm else torch.zeros(OBS_DIM)
        scale = torch.from_numpy((norm.var + 1e-8) ** 0.5) if norm else torch.ones(OBS_DIM)
        self.register_buffer("obs_mean", mean.double())
        self.register_buffer("obs_scale", scale.double())

    def forward(self, obs: Tensor, step: Tensor) -> Tensor:
        raw = obs.double()
        if self.normalise:
            normalised = ((raw - self.obs_mean) / self.obs_scale).clamp(-10.0, 10.0)
        else:
            normalised = raw
        hand = raw[:, HAND.start : HAND.stop].float()
        return self.policy.mean_actions(normalised.float(), hand, step.float())


def export_run(run_dir: Path, out: Path, iteration: str | None = None) -> torch.jit.ScriptModule:
    """Trace the run's policy (its last checkpoint, or the one kept at ``iteration``) into a
    TorchScript file at ``out`` (written atomically); returns the traced module. UsageError
    where ``out`` cannot be written."""
    cfg, policy, norm = load_trained(run_dir, iteration)
    length = RunSettings.of(cfg).sampling.episode_length
    module = MeanActions(policy.eval().requires_grad_(False), norm, length)
    example = (torch.zeros(2, OBS_DIM, dtype=torch.float64), torch.tensor([0.0, 50.0]))
    with torch.no_grad(), warnings.catch_warnings():
        # the tracer warns about shape checks (constant for a policy), not data flow
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        traced = torch.jit.trace(module, example, check_trace=False)
    buffer = io.BytesIO()
    torch.jit.save(traced, buffer)
    try:
        write_atomic(out, buffer.getvalue())
    except OSError as exc:
        raise UsageError(f"cannot write {out}: {exc.strerror or exc}") from None
    return traced
