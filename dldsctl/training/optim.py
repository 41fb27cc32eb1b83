"""Adam over one flat parameter buffer, with the global gradient-norm clip fused in.

The networks here are tiny, so a PPO minibatch step is dominated by per-tensor overhead: torch's
``clip_grad_norm_`` and ``Adam.step`` touch every parameter tensor separately. Here every
parameter of the module is a view into one flat tensor and every gradient a view into another,
so zeroing, clipping and the Adam update are a handful of vector operations whatever the
number of tensors. The update is torch.optim.Adam's (no weight decay, no AMSGrad) with a
learning rate per named parameter group (Appendix C: the LDS units learn at 1e-3).
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import nn


class FlatAdam:
    """Adam with ``max_grad_norm`` clipping for all parameters of ``module``.

    ``groups`` maps a group name to the parameters with that learning rate; parameters of the
    module not named in any group form the group ``"net"`` with learning rate ``lr``.
    ``clip_apart``: parameters whose gradient is clipped on its own, apart from the rest (as if
    they had their own optimiser: garage's value function); by default one global clip.
    """

    def __init__(
        self,
        module: nn.Module,
        lr: float,
        groups: dict[str, tuple[list[nn.Parameter], float]] | None = None,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-5,
        clip_apart: list[nn.Parameter] | None = None,
    ) -> None:
        params = list(module.parameters())
        named = {id(p): name for name, (ps, _) in (groups or {}).items() for p in ps}
        rates = {"net": lr, **{name: rate for name, (_, rate) in (groups or {}).items()}}
        total = sum(p.numel() for p in params)
        like = params[0]
        self.flat = torch.empty(total, dtype=like.dtype, device=like.device)
        self.grad = torch.zeros_like(self.flat)
        self.lr = torch.empty_like(self.flat)
        apart = {id(p) for p in clip_apart or []}
        self.apart: torch.Tensor | None = torch.zeros_like(self.flat) if apart else None
        self.param_groups: list[dict[str, Any]] = [
            {"name": name, "lr": rate, "params": []} for name, rate in rates.items()
        ]
        by_name = {g["name"]: g for g in self.param_groups}
        offset = 0
        self._ranges: dict[int, tuple[int, int]] = {}
        for p in params:
            n = p.numel()
            self._ranges[id(p)] = (offset, offset + n)
            self.flat[offset : offset + n].copy_(p.data.reshape(-1))
            p.data = self.flat[offset : offset + n].view_as(p)
            p.grad = self.grad[offset : offset + n].view_as(p)
            name = named.get(id(p), "net")
            self.lr[offset : offset + n] = rates[name]
            if self.apart is not None and id(p) in apart:
                self.apart[offset : offset + n] = 1.0
            by_name[name]["params"].append(p)
            offset += n
        self.param_groups = [g for g in self.param_groups if g["params"]]
        self._rates = self.lr.clone()
        self.betas, self.eps = betas, eps
        self.steps = 0
        self.exp_avg = torch.zeros_like(self.flat)
        self.exp_avg_sq = torch.zeros_like(self.flat)

    def hold(self, parameters: list[nn.Parameter] | None) -> None:
        """Keep ``parameters`` where they are (learning rate 0) while their Adam moments go on
        accumulating their gradients; None releases every parameter. The learning rates change
        in place, so a compiled step sees them too."""
        rates = self._rates.clone()
        for p in parameters or []:
            start, end = self._ranges[id(p)]
            rates[start:end] = 0.0
        self.lr.copy_(rates)

    def zero_grad(self) -> None:
        self.grad.zero_()

    def step(self, max_grad_norm: float | None = None) -> None:
        """Clip the gradient to ``max_grad_norm`` (as clip_grad_norm_), then one Adam step."""
        if max_grad_norm is not None:
            self.grad.mul_(self._clip_scale(self.grad, max_grad_norm))
        beta1, beta2 = self.betas
        self.steps += 1
        self.exp_avg.lerp_(self.grad, 1 - beta1)
        self.exp_avg_sq.mul_(beta2).addcmul_(self.grad, self.grad, value=1 - beta2)
        bias1 = 1 - beta1**self.steps
        bias2 = 1 - beta2**self.steps
        denom = (self.exp_avg_sq.sqrt() / math.sqrt(bias2)).add_(self.eps)
        self.flat.addcmul_(self.exp_avg / denom, self.lr, value=-1.0 / bias1)

    def _clip_scale(self, grad: torch.Tensor, max_grad_norm: float) -> torch.Tensor:
        """The factor of ``clip_grad_norm_``: one for the whole gradient, or (``clip_apart``)
        one per part, spread over the flat buffer."""
        if self.apart is None:
            norm = torch.linalg.vector_norm(grad)
            return torch.clamp(max_grad_norm / (norm + 1e-6), max=1.0)
        apart, rest = grad * self.apart, grad * (1 - self.apart)
        scale_apart = torch.clamp(max_grad_norm / (torch.linalg.vector_norm(apart) + 1e-6), max=1.0)
        scale_rest = torch.clamp(max_grad_norm / (torch.linalg.vector_norm(rest) + 1e-6), max=1.0)
        return self.apart * scale_apart + (1 - self.apart) * scale_rest

    def bias_corrections(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Count a step for ``traced_step``: 1 − β₁ᵗ and √(1 − β₂ᵗ) as tensors."""
        self.steps += 1
        beta1, beta2 = self.betas
        bias1 = torch.tensor(1 - beta1**self.steps)
        return bias1, torch.tensor(math.sqrt(1 - beta2**self.steps))

    def traced_step(
        self,
        grad: torch.Tensor,
        bias1: torch.Tensor,
        bias2_root: torch.Tensor,
        max_grad_norm: float,
    ) -> None:
        """``step`` for a flat gradient computed elsewhere (``torch.func`` in a compiled graph),
        with the bias corrections as tensors, so that one graph serves every step."""
        grad = grad * self._clip_scale(grad, max_grad_norm)
        beta1, beta2 = self.betas
        self.exp_avg.lerp_(grad, 1 - beta1)
        self.exp_avg_sq.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
        denom = (self.exp_avg_sq.sqrt() / bias2_root).add_(self.eps)
        self.flat.sub_(self.exp_avg / denom * self.lr / bias1)

    def state_dict(self) -> dict[str, Any]:
        return {
            "steps": self.steps,
            "exp_avg": self.exp_avg.clone(),
            "exp_avg_sq": self.exp_avg_sq.clone(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if "exp_avg" not in state or state["exp_avg"].shape != self.flat.shape:
            raise ValueError("optimiser state of another format or model (an older checkpoint?)")
        self.steps = int(state["steps"])
        self.exp_avg.copy_(state["exp_avg"])
        self.exp_avg_sq.copy_(state["exp_avg_sq"])
