"""FlatAdam: the same trajectory as torch.optim.Adam + clip_grad_norm_, in one flat buffer."""

import copy

import pytest
import torch
from torch import nn

from dldsctl.training.optim import FlatAdam


def two_modules() -> tuple[nn.Module, nn.Module]:
    torch.manual_seed(0)
    net = nn.Sequential(nn.Linear(5, 8), nn.Tanh(), nn.Linear(8, 3))
    net.register_parameter("unit", nn.Parameter(torch.randn(2, 3)))
    return net, copy.deepcopy(net)


def loss_of(net: nn.Module, x: torch.Tensor) -> torch.Tensor:
    return ((net(x) @ net.unit.T) ** 2).mean() * 50.0  # large, so the clip is active


@pytest.mark.parametrize("max_norm", [0.5, 1e6])
def test_flat_adam_follows_torch_adam_with_grad_clipping(max_norm):
    ours, ref = two_modules()
    flat = FlatAdam(ours, 3e-3, {"lds": ([ours.unit], 1e-2)}, eps=1e-5)
    ref_params = [p for n, p in ref.named_parameters() if n != "unit"]
    torch_adam = torch.optim.Adam(
        [{"params": ref_params, "lr": 3e-3}, {"params": [ref.unit], "lr": 1e-2}], eps=1e-5
    )
    gen = torch.Generator().manual_seed(1)
    for _ in range(25):
        x = torch.randn(16, 5, generator=gen)
        flat.zero_grad()
        loss_of(ours, x).backward()
        flat.step(max_norm)
        torch_adam.zero_grad()
        loss_of(ref, x).backward()
        nn.utils.clip_grad_norm_(ref.parameters(), max_norm)
        torch_adam.step()
    for (name, a), b in zip(ours.named_parameters(), ref.parameters(), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6, msg=name)
    assert not torch.allclose(ours.unit, two_modules()[0].unit)


def test_flat_adam_state_round_trip_continues_identically():
    a, b = two_modules()
    opt_a = FlatAdam(a, 1e-2)
    gen = torch.Generator().manual_seed(2)
    xs = [torch.randn(8, 5, generator=gen) for _ in range(6)]
    for x in xs[:3]:
        opt_a.zero_grad()
        loss_of(a, x).backward()
        opt_a.step(0.5)
    b.load_state_dict(a.state_dict())
    opt_b = FlatAdam(b, 1e-2)
    opt_b.load_state_dict(opt_a.state_dict())
    for x in xs[3:]:
        for net, opt in ((a, opt_a), (b, opt_b)):
            opt.zero_grad()
            loss_of(net, x).backward()
            opt.step(0.5)
    for p, q in zip(a.parameters(), b.parameters(), strict=True):
        assert torch.equal(p, q)


def test_clipping_a_network_apart_is_two_adams_each_with_its_own_clip():
    """grad_clip=per-network: the critic (here the last layer) clipped on its own, as if it had
    its own torch Adam; with the clip active, one global clip gives another trajectory."""
    ours, ref = two_modules()
    apart = list(ours[2].parameters())
    flat = FlatAdam(ours, 3e-3, eps=1e-5, clip_apart=apart)
    ref_apart = list(ref[2].parameters())
    ref_rest = [p for p in ref.parameters() if all(p is not q for q in ref_apart)]
    adams = [torch.optim.Adam(ps, lr=3e-3, eps=1e-5) for ps in (ref_apart, ref_rest)]
    gen = torch.Generator().manual_seed(3)
    for _ in range(25):
        x = torch.randn(16, 5, generator=gen)
        flat.zero_grad()
        loss_of(ours, x).backward()
        flat.step(0.5)
        for adam in adams:
            adam.zero_grad()
        loss_of(ref, x).backward()
        for params, adam in zip((ref_apart, ref_rest), adams, strict=True):
            nn.utils.clip_grad_norm_(params, 0.5)
            adam.step()
    for (name, a), b in zip(ours.named_parameters(), ref.parameters(), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6, msg=name)
    joint, _ = two_modules()
    joint_opt = FlatAdam(joint, 3e-3, eps=1e-5)
    gen = torch.Generator().manual_seed(3)
    for _ in range(25):
        joint_opt.zero_grad()
        loss_of(joint, torch.randn(16, 5, generator=gen)).backward()
        joint_opt.step(0.5)
    assert not torch.allclose(joint[2].weight, ours[2].weight, atol=1e-5)
