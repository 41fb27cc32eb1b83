"""PPO over decisions that each apply k actions (paper §4.6, Algorithm 2; Appendix C values).

Two ways to credit a decision's actions (config key ``credit``, see ``Batch``): per env step
(each applied action is a PPO term with its own per-step GAE advantage) or per decision
(Algorithm 2: between decisions the discount is γ^{n} with n the env steps the decision
applied, GAE runs over decisions). Episodes end only by the time limit (Metaworld never
terminates), which is a truncation: the last step bootstraps from V of the state where the
episode was cut.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch

from dldsctl.training.cloning import BC_MINIBATCH, CloningData, demo_nll, moved
from dldsctl.training.optim import FlatAdam
from dldsctl.training.policies.base import (
    KStepGaussian,
    KStepPolicy,
    entropy,
    log_prob,
    step_log_probs,
)
from dldsctl.training.sampler import Round
from dldsctl.training.settings import PPOSettings


def decision_advantages(
    rewards: np.ndarray,
    lengths: np.ndarray,
    values: np.ndarray,
    last_values: np.ndarray,
    gamma: float,
    lam: float,
) -> tuple[np.ndarray, np.ndarray]:
    """GAE over the D decisions of one episode per env.

    A decision of n env steps is discounted by γⁿ and its trace decays by λⁿ, so λ keeps its
    per-env-step meaning and k = 1 is the usual GAE (A_i = δ_i + γⁿ λⁿ A_{i+1}).

    rewards, values: (D, N); lengths: (D,) env steps per decision; last_values: (N,) the value
    of the state after the last decision, bootstrapped because the episode was truncated.
    Returns advantages and value targets, both (D, N).
    """
    d = rewards.shape[0]
    adv = np.zeros_like(rewards)
    next_value = last_values
    running = np.zeros_like(last_values)
    for i in reversed(range(d)):
        discount = gamma ** lengths[i]
        delta = rewards[i] + discount * next_value - values[i]
        running = delta + discount * lam ** lengths[i] * running
        adv[i] = running
        next_value = values[i]
    return adv, adv + values


@dataclass
class Batch:
    """The decisions of one iteration as tensors; B decisions, c credit terms per decision.

    ``credit: decision`` (Algorithm 2): one term per decision (c = 1), its log-probability that
    of all k actions, its advantage from GAE over decisions, its value target at the
    decision's state. ``credit: step``: one term per applied action (c = k), each with the
    per-env-step GAE advantage of the step it was applied at and that step's state for the
    critic. Given the decision's earlier actions (on which it depends through the shared
    offset of coherent exploration), the action at t+i was drawn independently of what the
    env did before t+i, so its term is log π(a_{t+i} | s_t, a_t…a_{t+i−1}), V(s_{t+i}) is a
    valid baseline for it and the estimator stays unbiased, while it no longer charges an
    action with the rewards that came before it.
    """

    obs: torch.Tensor  # (B, obs_dim) decision states, normalised
    hand: torch.Tensor  # (B, 3)
    step: torch.Tensor  # (B,)
    actions: torch.Tensor  # (B, k, 4)
    log_probs: torch.Tensor  # (B, c)
    advantages: torch.Tensor  # (B, c)
    returns: torch.Tensor  # (B, c) value targets
    value_obs: torch.Tensor  # (B, c, obs_dim) the states the value targets belong to
    mask: torch.Tensor | None = None  # (B, c) terms of actions that were applied; None: all
    # (B, k, 4) the reference policy's mean actions at the decision states (``demo_anchor``);
    # set by the trainer, not by ``from_rounds``
    anchor: torch.Tensor | None = None
    env_steps: int = 0  # the actions the B decisions applied (0: one each)

    def tensor_fields(self) -> list[str]:
        """The names of the batch's tensors (those set), each with B rows."""
        return [f for f in TENSOR_FIELDS if getattr(self, f) is not None]

    @staticmethod
    def from_rounds(
        rounds: list[Round], gamma: float, lam: float, value_fn: Callable | None = None
    ) -> Batch:
        """Decision credit, or step credit when the rounds recorded every step (needs
        ``value_fn``, the critic, for the states inside decisions)."""
        parts: dict[str, list[np.ndarray]] = {k: [] for k in ROUND_FIELDS}
        for r in rounds:
            d, n = r.obs.shape[:2]
            parts["obs"].append(r.obs.reshape(d * n, -1))
            parts["hand"].append(r.hand.reshape(-1, 3))
            parts["step"].append(np.repeat(r.step, n).astype(np.float32))
            parts["actions"].append(r.actions.reshape(d * n, *r.actions.shape[2:]))
            if r.step_obs is None:
                adv, ret = decision_advantages(
                    r.rewards, r.lengths, r.values, r.last_values, gamma, lam
                )
                parts["log_probs"].append(r.log_probs.sum(-1).reshape(-1, 1))
                parts["advantages"].append(adv.reshape(-1, 1))
                parts["returns"].append(ret.reshape(-1, 1))
                parts["value_obs"].append(r.obs.reshape(d * n, 1, -1))
                parts["mask"].append(np.ones((d * n, 1)))
                continue
            steps, k = r.step_rewards.shape[0], r.actions.shape[2]
            values = value_fn(r.step_obs.reshape(steps * n, -1)).reshape(steps, n)
            adv, ret = decision_advantages(
                r.step_rewards, np.ones(steps, dtype=int), values, r.last_values, gamma, lam
            )
            offsets = np.arange(k)
            rows = np.minimum(r.step[:, None] + offsets, steps - 1)  # (D, k)
            applied = offsets[None, :] < r.lengths[:, None]  # (D, k)
            applied = np.broadcast_to(applied[:, None, :], (d, n, k)).reshape(d * n, k)
            parts["log_probs"].append(r.log_probs.reshape(d * n, k))
            parts["advantages"].append(adv[rows].transpose(0, 2, 1).reshape(d * n, k))
            parts["returns"].append(ret[rows].transpose(0, 2, 1).reshape(d * n, k))
            parts["value_obs"].append(r.step_obs[rows].transpose(0, 2, 1, 3).reshape(d * n, k, -1))
            parts["mask"].append(applied.astype(np.float32))
        tensors = {
            k: torch.as_tensor(np.concatenate(v), dtype=torch.float32) for k, v in parts.items()
        }
        if bool((tensors["mask"] == 1).all()):
            tensors["mask"] = None
        env_steps = sum(int(r.lengths.sum()) * r.obs.shape[1] for r in rounds)
        return Batch(**tensors, env_steps=env_steps)


#: The Batch fields that hold tensors of B rows.
TENSOR_FIELDS = tuple(f for f in Batch.__dataclass_fields__ if f != "env_steps")
#: The Batch fields ``from_rounds`` builds from the collected rounds.
ROUND_FIELDS = tuple(f for f in TENSOR_FIELDS if f != "anchor")


def _masked_mean(x: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    return x.mean() if mask is None else (x * mask).sum() / mask.sum()


def normalise_advantages(adv: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """Per minibatch (dim 0): zero mean, unit std over its (applied) terms."""
    flat = adv.flatten(1)
    if mask is None:
        return (adv - flat.mean(1).view(-1, 1, 1)) / (flat.std(1).view(-1, 1, 1) + 1e-8)
    m = mask.flatten(1)
    count = m.sum(1)
    mean = (flat * m).sum(1) / count
    var = (((flat - mean[:, None]) ** 2) * m).sum(1) / (count - 1).clamp(min=1)
    return (adv - mean.view(-1, 1, 1)) / (var.sqrt().view(-1, 1, 1) + 1e-8) * mask


def make_optimizer(
    policy: KStepPolicy,
    lr: float,
    lds_lr: float,
    grad_clip: str = "global",
    critic_lr: float | None = None,
) -> FlatAdam:
    """Adam with a separate learning rate for the policy's LDS parameters (Appendix C) and,
    where ``critic_lr`` is given, for the critic; ``grad_clip`` "per-network" clips the
    critic's gradient apart from the actor's."""
    lds = policy.lds_parameters()
    critic = list(policy.critic.parameters())
    apart = critic if grad_clip == "per-network" else None
    groups = {"lds": (lds, lds_lr)} if lds else {}
    if critic_lr is not None:
        groups["critic"] = (critic, critic_lr)
    return FlatAdam(policy, lr, groups, eps=1e-5, clip_apart=apart)


#: The Batch fields a minibatch loss reads, in ``minibatch_loss``'s argument order.
LOSS_FIELDS = ("obs", "hand", "step", "actions", "log_probs", "value_obs", "returns")

#: The statistics of ``minibatch_loss``, in the order of its stats tensor.
STAT_NAMES = ("policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction")
APPROX_KL = STAT_NAMES.index("approx_kl")


@dataclass(frozen=True)
class LossSettings:
    """The constants of ``minibatch_loss``; ``per_step``: one term per applied action (step
    credit) rather than per decision."""

    clip: float
    value_coef: float
    entropy_coef: float
    per_step: bool

    @staticmethod
    def of(settings: PPOSettings, per_step: bool) -> LossSettings:
        return LossSettings(settings.clip, settings.value_coef, settings.entropy_coef, per_step)


class Minibatch(NamedTuple):
    """One minibatch of decisions, as ``minibatch_loss`` reads it: the ``LOSS_FIELDS`` of the
    batch (``old_log_probs`` is its ``log_probs``), the normalised advantages and the mask of
    the applied steps (None: every step counts). A named tuple, so the compiled step traces it
    as the tensors it holds."""

    obs: torch.Tensor
    hand: torch.Tensor
    step: torch.Tensor
    actions: torch.Tensor
    old_log_probs: torch.Tensor
    value_obs: torch.Tensor
    returns: torch.Tensor
    advantages: torch.Tensor
    mask: torch.Tensor | None


def minibatch_loss(
    policy: KStepPolicy,
    batch: Minibatch,
    settings: LossSettings,
    demo: tuple[torch.Tensor, ...] | None = None,
    anchor: tuple[torch.Tensor, torch.Tensor] | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The PPO loss of one minibatch (clipped surrogate + value loss − entropy bonus) and its
    statistics (policy loss, value loss, entropy, approximate KL, clip fraction, no gradient).

    ``demo``: demo samples (obs, hand, step, expert actions, mask) and a weight w: w times
    their ``demo_nll`` joins the actor's loss (the DAPG-style demo term). ``anchor``: the
    reference policy's mean actions at the minibatch's states and a weight w: w times
    ``anchor_distance`` joins it (``demo_anchor``)."""
    clip, mask = settings.clip, batch.mask
    # -- policy loss: the clipped surrogate of the probability ratio ------------------------
    dist = policy.distribution(batch.obs, batch.hand, batch.step)
    if settings.per_step:
        new_logp = step_log_probs(dist, batch.actions)
    else:
        new_logp = log_prob(dist, batch.actions)
    log_ratio = new_logp.view(batch.obs.shape[0], -1) - batch.old_log_probs
    ratio = log_ratio.exp()
    adv = batch.advantages
    surrogate = torch.min(ratio * adv, ratio.clamp(1 - clip, 1 + clip) * adv)
    policy_loss = -_masked_mean(surrogate, mask)
    # -- value loss: the critic's squared error to the returns -------------------------------
    value = policy.value(batch.value_obs)
    value_loss = 0.5 * _masked_mean((value - batch.returns) ** 2, mask)
    # -- entropy bonus and the demo-seeded run's terms --------------------------------------
    ent = entropy(dist)
    loss = policy_loss + settings.value_coef * value_loss
    if settings.entropy_coef:
        loss = loss - settings.entropy_coef * ent
    if demo is not None:
        *samples, weight = demo
        loss = loss + weight * demo_nll(policy, *samples)
    if anchor is not None:
        reference, weight = anchor
        loss = loss + weight * anchor_distance(dist, reference)
    # -- statistics: approximate KL (the KL stop reads it) and the clip fraction ------------
    with torch.no_grad():
        approx_kl = _masked_mean((ratio - 1) - log_ratio, mask)
        clipped = _masked_mean(((ratio - 1).abs() > clip).float(), mask)
        stats = torch.stack([policy_loss, value_loss, ent, approx_kl, clipped])
    return loss, stats


def anchor_distance(dist: KStepGaussian, reference: torch.Tensor) -> torch.Tensor:
    """½ Σ over a decision's k × 4 action numbers of ((μ − μ_ref) / σ)², averaged over the
    decisions: the KL divergence from a reference policy of the same noise σ (held constant
    here, so the term moves the means only) to the policy, for diagonal noise."""
    z = (dist.mean - reference) * torch.exp(-dist.log_std.detach())
    return 0.5 * (z**2).sum((-2, -1)).mean()


@dataclass
class DemoTerm:
    """The demo term of one iteration: the demo samples, their observations normalised as the
    policy sees them now, and the term's weight; ``shift`` > 0: each drawn sample is moved by
    an offset up to that in x and y (``cloning.moved``), observations scaled by ``normalise``."""

    data: CloningData
    obs: torch.Tensor
    weight: float
    shift: float = 0.0
    normalise: Callable[[np.ndarray], np.ndarray] | None = None

    def draw(self, size: int, generator: torch.Generator) -> tuple[torch.Tensor, ...]:
        """``size`` samples drawn with replacement, and the weight as a tensor."""
        index = torch.randint(len(self.data), (size,), generator=generator)
        samples = self.data.select(index, self.obs)
        if self.shift:
            assert self.normalise is not None, "a shifted demo term needs the normaliser"
            raw = self.data.obs[index.numpy()]
            samples = moved(samples, raw, self.normalise, self.shift, generator)
        return (*samples, torch.tensor(self.weight))


@dataclass(frozen=True)
class SeededUpdate:
    """What a demo-seeded run adds to an update: the demo term; ``target_kl`` > 0, a stop at
    the first minibatch whose approximate KL exceeds 1.5 × target_kl (as SB3's target_kl),
    after that minibatch's step; with ``hold_on_stop`` only those parameters stop there (held
    at learning rate 0) and the update goes on for the others (the critic); the weight of the
    anchor term."""

    demo: DemoTerm | None = None
    target_kl: float = 0.0
    hold_on_stop: list[torch.nn.Parameter] | None = None
    anchor_weight: float = 0.0


def ppo_update(
    policy: KStepPolicy,
    optimizer: FlatAdam,
    batch: Batch,
    settings: PPOSettings,
    loss_settings: LossSettings,
    generator: torch.Generator,
    compiled_step: Callable[..., torch.Tensor] | None = None,
    seeded: SeededUpdate | None = None,
) -> dict[str, float]:
    """Clipped-surrogate PPO epochs over shuffled minibatches; returns mean loss statistics.

    ``compiled_step`` (config key ``compile``, ``dldsctl.training.compiled``) replaces a minibatch's
    eager loss, backward and optimiser step with one compiled call of the same maths.

    Each epoch shuffles the whole batch once (one gather per field) and normalises the
    advantages of all its minibatches at once; the minibatches are then slices. ``demo``: each
    minibatch also draws demo samples for the demo term (``seeded``, a demo-seeded run's
    additions, ``SeededUpdate``). A batch with ``anchor`` (the reference's mean actions) adds
    the anchor term."""
    seeded = seeded or SeededUpdate()
    demo, target_kl, hold_on_stop = seeded.demo, seeded.target_kl, seeded.hold_on_stop
    size = batch.obs.shape[0]
    count, mb = settings.minibatch_shape(size, batch.env_steps or size)
    fields = batch.tensor_fields()
    stats: list[torch.Tensor] = []
    kl_exceeded = False
    weight = torch.tensor(seeded.anchor_weight)
    for _ in range(settings.epochs):
        if kl_exceeded and hold_on_stop is None:
            break
        order = torch.randperm(size, generator=generator)[: count * mb]
        shuffled = {name: getattr(batch, name)[order] for name in fields}
        mask_all = shuffled["mask"].view(count, mb, -1) if batch.mask is not None else None
        adv_all = shuffled["advantages"].view(count, mb, -1)
        if mb > 1:
            adv_all = normalise_advantages(adv_all, mask_all)
        for i in range(count):
            part = slice(i * mb, (i + 1) * mb)
            mask = mask_all[i] if mask_all is not None else None
            tensors = (*(shuffled[name][part] for name in LOSS_FIELDS), adv_all[i], mask)
            demo_tensors = demo.draw(max(mb, BC_MINIBATCH), generator) if demo else None
            anchor = (shuffled["anchor"][part], weight) if batch.anchor is not None else None
            if compiled_step is not None:
                extra = (*(anchor or (None, None)), *(demo_tensors or ()))
                stats.append(compiled_step(*tensors, *extra))
            else:
                loss, mb_stats = minibatch_loss(
                    policy, Minibatch(*tensors), loss_settings, demo_tensors, anchor
                )
                optimizer.zero_grad()
                loss.backward()
                optimizer.step(settings.max_grad_norm)
                stats.append(mb_stats)
            if kl_exceeded or not target_kl or float(stats[-1][APPROX_KL]) <= 1.5 * target_kl:
                continue
            kl_exceeded = True
            if hold_on_stop is None:
                break
            optimizer.hold(hold_on_stop)
    means = torch.stack(stats).double().mean(0).tolist()
    return dict(zip(STAT_NAMES, means, strict=True))
