"""The PPO minibatch step as one torch.compile graph (config key ``compile``).

A minibatch step of these tiny networks costs per tensor operation, not per number: eager, it
is ~320 operations (forward, backward, clip, Adam), some 10 µs each on one core, so the update
rather than the env limits a k-step policy's throughput. Here the loss (``ppo.minibatch_loss``),
its gradient (``torch.func.grad_and_value``), the global gradient-norm clip and the Adam update
of ``FlatAdam`` (on its flat buffers, in place) are traced into one graph that inductor
compiles to C++, and a step takes about a quarter of the time. The price is a compile in every
run process (~25-35 s on a cold cache, a few seconds once inductor's on-disk cache holds the
graph) and float rounding that differs from eager mode, which is why it is a config key, off by
default: the committed results are eager runs.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.func import functional_call, grad_and_value

from dldsctl.training.optim import FlatAdam
from dldsctl.training.policies.base import KStepPolicy
from dldsctl.training.ppo import LOSS_FIELDS, LossSettings, Minibatch, minibatch_loss

#: ``minibatch_loss``'s batch arguments: the LOSS_FIELDS, the advantages and the mask; then
#: the anchor term's two (reference mean actions and weight, both None without it); any
#: tensors after them are the demo term's.
BATCH_ARGUMENTS = len(LOSS_FIELDS) + 2
ANCHOR_ARGUMENTS = 2


class _Loss(nn.Module):
    """``minibatch_loss`` as a module call, so ``functional_call`` can swap its parameters."""

    def __init__(self, policy: KStepPolicy, settings: LossSettings) -> None:
        super().__init__()
        self.policy, self.settings = policy, settings

    def forward(self, *tensors: Tensor | None) -> tuple[Tensor, Tensor]:
        batch = tensors[:BATCH_ARGUMENTS]
        anchor = tensors[BATCH_ARGUMENTS : BATCH_ARGUMENTS + ANCHOR_ARGUMENTS]
        demo = tensors[BATCH_ARGUMENTS + ANCHOR_ARGUMENTS :]
        anchored = anchor if anchor[0] is not None else None
        return minibatch_loss(self.policy, Minibatch(*batch), self.settings, demo or None, anchored)


class CompiledMinibatchStep:
    """Loss, gradient and ``optimizer.traced_step`` (clip to ``max_grad_norm``, one Adam step),
    compiled for fixed shapes; a call returns the loss statistics."""

    def __init__(
        self,
        policy: KStepPolicy,
        optimizer: FlatAdam,
        settings: LossSettings,
        max_grad_norm: float,
    ) -> None:
        import torch._inductor.config as inductor_config  # loads inductor: only with compile

        # at these sizes the Python wrapper around the kernels costs more than the kernels
        inductor_config.cpp_wrapper = True
        named = list(policy.named_parameters())
        self._names = ["policy." + name for name, _ in named]
        self._shapes = [p.shape for _, p in named]
        self._sizes = [p.numel() for _, p in named]
        self._loss = _Loss(policy, settings)
        self._optimizer = optimizer
        self._max_grad_norm = max_grad_norm
        self._step = torch.compile(self._graph, dynamic=False)

    def _loss_of(self, params: dict[str, Tensor], *tensors: Tensor | None) -> tuple[Tensor, Tensor]:
        return functional_call(self._loss, params, tensors)

    def _graph(self, bias1: Tensor, bias2_root: Tensor, *tensors: Tensor | None) -> Tensor:
        views = self._optimizer.flat.split(self._sizes)
        params = {n: v.view(s) for n, v, s in zip(self._names, views, self._shapes, strict=True)}
        grads, (_, stats) = grad_and_value(self._loss_of, has_aux=True)(params, *tensors)
        grad = torch.cat([grads[n].reshape(-1) for n in self._names])
        self._optimizer.traced_step(grad, bias1, bias2_root, self._max_grad_norm)
        return stats

    def __call__(self, *tensors: Tensor | None) -> Tensor:
        """``tensors``: ``minibatch_loss``'s batch arguments (``LOSS_FIELDS``, advantages,
        mask), the anchor term's two (or two Nones), then the demo term's tensors if any."""
        return self._step(*self._optimizer.bias_corrections(), *tensors)
