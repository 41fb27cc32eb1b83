"""The policy interface of the training engine (paper Algorithm 2, lines 6-13).

A decision at episode step t maps the normalised observation, the raw hand position y_t and t
to the mean of k actions (k × 4: xyz in action units, grab effort); the distribution is a
Gaussian over all k × 4 numbers, so one decision has one log-probability. Its noise is either
independent per action number (a diagonal Gaussian) or coherent over the k steps: each of the
4 action numbers gets one offset c·u shared by the decision's k steps on top of independent
per-step noise s_i·e_i, a one-factor Gaussian with covariance diag(s²) + c²·11ᵀ per number
(exploration of whole k-step motions rather than of single steps).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor, nn

_HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)

#: Initial log of the shared (coherent) noise scale c under ``init_noise: per-step`` (runs
#: stored before the split): 1, on top of a per-step scale of exp(init_log_std).
INIT_SHARED_LOG_STD = 0.0
#: ``init_noise: split``: log of the per-step and the shared scale, each exp(init_log_std)/√2,
#: relative to init_log_std, so that s² + c² = exp(2 · init_log_std), the marginal variance of
#: every other policy's action numbers.
SPLIT_LOG_STD_SHIFT = -0.5 * math.log(2.0)


@dataclass
class KStepGaussian:
    """The Gaussian over the (B, k, 4) actions of a decision (no torch.distributions object:
    its argument checks cost more than the tiny networks here). Diagonal when
    ``shared_log_std`` is None; otherwise one-factor: a = mean + c·u + s·e, u ~ N(0, 1) per
    decision and action number, e ~ N(0, 1) per step."""

    mean: Tensor
    log_std: Tensor  # (k, 4) per-step scale s, shared by the batch
    shared_log_std: Tensor | None = None  # (4,) scale c of the offset shared by the k steps
    fixed: dict[str, Tensor] | None = None  # the policy's ``held_fixed`` store, if it holds

    def term(self, name: str, compute: Callable[[], Tensor]) -> Tensor:
        """A term of the scales alone: ``compute()``, or the one kept in ``fixed``."""
        return kept(self.fixed, name, compute)

    def sample(self, generator: torch.Generator | None = None) -> Tensor:
        """Actions drawn from ``generator`` (torch's global one if None)."""
        std = self.term("std", self.log_std.exp)
        if self.shared_log_std is None:
            return self.mean + std * _normal_like(self.mean, generator)
        shared = _normal_like(self.mean[:, :1], generator)
        return (
            self.mean
            + self.term("shared std", self.shared_log_std.exp) * shared
            + std * _normal_like(self.mean, generator)
        )


def kept(store: dict[str, Tensor] | None, name: str, compute: Callable[[], Tensor]) -> Tensor:
    """``store[name]``, computed by ``compute()`` the first time; computed every time without
    a store."""
    if store is None:
        return compute()
    try:
        return store[name]
    except KeyError:
        value = store[name] = compute()
        return value


def _normal_like(like: Tensor, generator: torch.Generator | None) -> Tensor:
    """Standard normal numbers of ``like``'s shape and dtype (``randn_like`` takes no generator)."""
    return torch.randn(like.shape, generator=generator, dtype=like.dtype, device=like.device)


class TanhMLP(nn.Sequential):
    """Linear layers with tanh between them, run by the functional ops that ``nn.Linear`` and
    ``nn.Tanh`` call (the same numbers): a module call per layer costs more than the layer's
    arithmetic at these sizes. The layers and their state-dict names are ``nn.Sequential``'s."""

    def forward(self, x: Tensor) -> Tensor:
        for layer in self:
            if isinstance(layer, nn.Linear):
                x = nn.functional.linear(x, layer.weight, layer.bias)
            else:
                x = torch.tanh(x)
        return x


def mlp(sizes: list[int], out_scale: float = 1.0) -> TanhMLP:
    """A tanh MLP; the last layer's weights are scaled by ``out_scale`` (small for heads)."""
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        linear = nn.Linear(sizes[i], sizes[i + 1])
        last = i == len(sizes) - 2
        nn.init.orthogonal_(linear.weight, gain=out_scale if last else 2**0.5)
        nn.init.zeros_(linear.bias)
        layers.append(linear)
        if not last:
            layers.append(nn.Tanh())
    return TanhMLP(*layers)


@dataclass(frozen=True)
class PolicyShape:
    """What every k-step policy is built from: the observation size, k (config key
    ``rollout``, 1 for ``ppo``), the hidden widths of its MLPs and its initial noise."""

    obs_dim: int
    rollout: int
    hidden_sizes: list[int]
    init_log_std: float
    coherent: bool  # config key ``exploration``: coherent (True) or independent
    split_noise: bool = True  # config key ``init_noise``: split (True) or per-step

    def initial_log_stds(self) -> tuple[float, float | None]:
        """The initial log of the per-step scale s and of the shared scale c (None: no shared
        offset, at k = 1 or with independent exploration)."""
        if not (self.coherent and self.rollout > 1):
            return self.init_log_std, None
        if self.split_noise:
            both = self.init_log_std + SPLIT_LOG_STD_SHIFT
            return both, both
        return self.init_log_std, INIT_SHARED_LOG_STD


@dataclass(frozen=True)
class PolicySettings:
    """What a policy family is built from, read once from a run's config
    (``policies/build.policy_settings``): the shape every family shares, the episode length,
    the built-in options beyond the shape (None where the algorithm does not take one) and a
    plugin's own options by name, typed as its ``Algorithm.options`` declare them."""

    shape: PolicyShape
    episode_length: int
    units: int | None = None  # n, the dLDS units
    residual: bool | None = None  # whether a learned per-step residual is added
    dt: float | None = None  # the Euler step of the LDS integration
    extra: Mapping[str, Any] = field(default_factory=dict)


class KStepPolicy(nn.Module):
    """Base class: a critic V(s), a learned log-std per action number, and ``mean_actions``.

    A policy family builds itself from a run's settings with ``from_settings`` (the registry
    of ``training/algos.py`` names the family and its fixed arguments).
    """

    def __init__(self, shape: PolicyShape) -> None:
        super().__init__()
        self.rollout = shape.rollout
        self.critic = mlp([shape.obs_dim, *shape.hidden_sizes, 1], out_scale=1.0)
        per_step, shared = shape.initial_log_stds()
        self.log_std = nn.Parameter(torch.full((shape.rollout, 4), float(per_step)))
        # Coherent exploration needs k > 1 steps to share an offset; at k = 1 it is off.
        self.shared_log_std = (
            nn.Parameter(torch.full((4,), float(shared))) if shared is not None else None
        )
        self._fixed_terms: dict[str, Any] | None = None  # ``held_fixed``'s store

    @contextmanager
    def held_fixed(self) -> Iterator[None]:
        """While the parameters do not change (a round's collection, under inference mode),
        terms that read only them are computed once (``once``) instead of at every decision:
        the same operations on the same numbers, so the same results."""
        self._fixed_terms = {}
        try:
            yield
        finally:
            self._fixed_terms = None

    def once(self, name: str, compute: Callable[[], Tensor]) -> Tensor:
        """``compute()``, kept under ``name`` while ``held_fixed`` holds (else computed)."""
        return kept(self._fixed_terms, name, compute)

    @classmethod
    def from_settings(cls, settings: PolicySettings, **fixed: Any) -> KStepPolicy:
        """The policy of a run's settings (a family with options reads them here)."""
        return cls(settings.shape, **fixed)

    def mean_actions(self, obs: Tensor, hand: Tensor, step: Tensor) -> Tensor:
        """Mean of the k actions, (B, k, 4). ``obs`` normalised, ``hand`` raw, ``step`` (B,)."""
        raise NotImplementedError

    def distribution(self, obs: Tensor, hand: Tensor, step: Tensor) -> KStepGaussian:
        mean = self.mean_actions(obs, hand, step)
        return KStepGaussian(mean, self.log_std, self.shared_log_std, self._fixed_terms)

    def value(self, obs: Tensor) -> Tensor:
        return self.critic(obs).squeeze(-1)

    def action_std(self) -> float:
        """The std each action number is sampled with, per-step and shared parts combined
        (√(s² + c²)), averaged over the decision's k × 4 numbers (metrics column
        ``action_std``)."""
        with torch.no_grad():
            var = torch.exp(2 * self.log_std)
            if self.shared_log_std is not None:
                var = var + torch.exp(2 * self.shared_log_std)
            return float(var.sqrt().double().mean())

    def lds_parameters(self) -> list[nn.Parameter]:
        """Parameters trained with ``lds_learning_rate`` (the global LDS units); none here."""
        return []


def step_log_probs(dist: KStepGaussian, actions: Tensor) -> Tensor:
    """The log-probability of each of a decision's k actions given the ones before it, (B, k)
    (sums over its 4 numbers); their sum over k is the decision's log-probability."""
    if dist.shared_log_std is not None:
        return _one_factor_step_log_probs(dist, actions)
    z = (actions - dist.mean) * dist.term("1 / std", lambda: torch.exp(-dist.log_std))
    return -0.5 * (z**2).sum(-1) - dist.term(
        "log normaliser", lambda: dist.log_std.sum(-1) + _HALF_LOG_2PI * z.shape[-1]
    )


def _one_factor_step_log_probs(dist: KStepGaussian, actions: Tensor) -> Tensor:
    """log p(a_i | a_0…a_{i−1}) of a = mean + c·u + s·e (per action number).

    Given the deviations z_j = a_j − mean_j of the steps before i, the shared u has precision
    P_i = 1 + c² Σ_{j<i} 1/s_j² and mean (c Σ_{j<i} z_j/s_j²) / P_i, so z_i is Gaussian with
    mean c·E[u] and variance s_i² + c²/P_i.
    """
    z = actions - dist.mean
    log_std, shared_log_std = dist.log_std, dist.shared_log_std
    inv_var = dist.term("1 / s²", lambda: torch.exp(-2 * log_std))  # (k, 4)
    c = dist.term("c", shared_log_std.exp)  # (4,)
    weighted = z * inv_var
    before = torch.cumsum(weighted, -2) - weighted  # Σ_{j<i} z_j / s_j²
    precision = dist.term(  # P_i, (k, 4)
        "precision", lambda: 1 + c * c * (torch.cumsum(inv_var, -2) - inv_var)
    )
    var = dist.term("variance", lambda: torch.exp(2 * log_std) + c * c / precision)
    dev = z - c * c * before / precision
    return (
        -0.5 * (dev * dev / var + dist.term("log variance", lambda: torch.log(var))) - _HALF_LOG_2PI
    ).sum(-1)


def log_prob(dist: KStepGaussian, actions: Tensor) -> Tensor:
    """One log-probability per decision: the sum over its k × 4 action numbers."""
    return step_log_probs(dist, actions).sum(-1)


def entropy(dist: KStepGaussian) -> Tensor:
    """Entropy of one decision's distribution (the same for every state)."""
    out = dist.log_std.sum() + (0.5 + _HALF_LOG_2PI) * dist.log_std.numel()
    if dist.shared_log_std is None:
        return out
    # log det(diag(s²) + c²11ᵀ) = Σ log s² + log(1 + c² Σ 1/s²), per action number
    c2 = torch.exp(2 * dist.shared_log_std)
    return out + 0.5 * torch.log1p(c2 * torch.exp(-2 * dist.log_std).sum(0)).sum()
