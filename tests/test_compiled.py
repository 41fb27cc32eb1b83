"""`compile=true`: torch.compile of the PPO minibatch loss (real Metaworld, tiny budgets)."""

import os

import pytest
import torch
import yaml
from helpers import TINY, dldsctl, metrics_without_clock

from dldsctl.compiled import compiled_minibatch_loss, compiler_available
from dldsctl.config import resolve_config
from dldsctl.envs import OBS_DIM
from dldsctl.ppo import minibatch_loss
from dldsctl.runner import build_policy

needs_compiler = pytest.mark.skipif(not compiler_available(), reason="no C++ compiler")


def _minibatch(k: int, size: int = 8) -> list[torch.Tensor]:
    gen = torch.Generator().manual_seed(0)
    obs = torch.randn(size, OBS_DIM, generator=gen)
    hand = torch.randn(size, 3, generator=gen) * 0.1
    step = torch.arange(size, dtype=torch.float32) * 10
    actions = torch.randn(size, k, 4, generator=gen)
    old = torch.randn(size, k, generator=gen) - 5
    value_obs = torch.randn(size, k, OBS_DIM, generator=gen)
    returns = torch.randn(size, k, generator=gen)
    adv = torch.randn(size, k, generator=gen)
    return [obs, hand, step, actions, old, value_obs, returns, adv]


@needs_compiler
def test_the_compiled_loss_and_its_gradient_equal_the_eager_ones():
    cfg = resolve_config("dlds", "reach-v3", 0, 1000, {})
    policy = build_policy(cfg)
    args = (*_minibatch(cfg["rollout"]), None, 0.1, 0.5, 0.0, True)
    results = []
    for fn in (minibatch_loss, compiled_minibatch_loss()):
        policy.zero_grad()
        loss, stats = fn(policy, *args)
        loss.backward()
        grads = torch.cat([p.grad.flatten() for p in policy.parameters()])
        results.append((loss.detach(), stats, grads))
    (eager_loss, eager_stats, eager_grad), (loss, stats, grad) = results
    torch.testing.assert_close(loss, eager_loss, rtol=1e-4, atol=1e-6)
    torch.testing.assert_close(stats, eager_stats, rtol=1e-4, atol=1e-6)
    assert eager_grad.abs().max() > 0
    torch.testing.assert_close(grad, eager_grad, rtol=1e-3, atol=1e-6)


@needs_compiler
def test_a_compiled_run_is_deterministic_across_processes(tmp_path):
    for name in ("a", "b"):
        res = dldsctl(
            "run",
            *("--algo", "dlds", "--task", "reach-v2", "--seed", "1", "--steps", "1000"),
            *("--set", "compile=true", "--results", str(tmp_path / name)),
            *TINY,
        )
        assert res.returncode == 0, res.stderr
    a, b = (next((tmp_path / n).rglob("metrics.csv")) for n in ("a", "b"))
    assert "compile=true" in str(a)
    assert yaml.safe_load((a.parent / "config.yaml").read_text())["compile"] is True
    rows = metrics_without_clock(a)
    assert len(rows) == 2 and rows == metrics_without_clock(b)


def test_compile_without_a_cpp_compiler_is_one_line_exit_2(tmp_path):
    env_path = os.environ.get("PATH")
    try:
        os.environ["PATH"] = str(tmp_path / "empty")
        res = dldsctl(
            *("run", "--algo", "ppo", "--task", "reach-v2", "--set", "compile=true"),
            *("--results", str(tmp_path)),
        )
    finally:
        os.environ["PATH"] = env_path or ""
    assert res.returncode == 2, res.stderr
    assert "C++ compiler" in res.stderr and "Traceback" not in res.stderr
    assert not any(tmp_path.rglob("config.yaml"))
