"""`compile=true`: the PPO minibatch step as one torch.compile graph (real Metaworld runs)."""

import os

import numpy as np
import pytest
import torch
import yaml
from helpers import TINY, dldsctl, metrics_without_clock

from dldsctl.env.metaworld import OBS_DIM
from dldsctl.storage.config import resolve_config
from dldsctl.toolchain import compiler_available
from dldsctl.training.cloning import CloningData
from dldsctl.training.compiled import CompiledMinibatchStep
from dldsctl.training.policies.build import build_policy
from dldsctl.training.ppo import (
    Batch,
    DemoTerm,
    LossSettings,
    SeededUpdate,
    make_optimizer,
    ppo_update,
)
from dldsctl.training.settings import PPOSettings, RunSettings

needs_compiler = pytest.mark.skipif(not compiler_available(), reason="no C++ compiler")


def _batch(k: int, size: int = 8) -> Batch:
    gen = torch.Generator().manual_seed(0)
    return Batch(
        obs=torch.randn(size, OBS_DIM, generator=gen),
        hand=torch.randn(size, 3, generator=gen) * 0.1,
        step=torch.arange(size, dtype=torch.float32) * 10,
        actions=torch.randn(size, k, 4, generator=gen),
        log_probs=torch.randn(size, k, generator=gen) - 5,
        advantages=torch.randn(size, k, generator=gen),
        returns=torch.randn(size, k, generator=gen),
        value_obs=torch.randn(size, k, OBS_DIM, generator=gen),
    )


@pytest.mark.slow
@needs_compiler
@pytest.mark.parametrize("grad_clip", ["global", "per-network"])
def test_a_compiled_minibatch_step_equals_the_eager_one(grad_clip):
    """Loss statistics and the parameters after two steps (gradient, clip, Adam) agree."""
    over = {"epochs": 2, "minibatches": 1, "grad_clip": grad_clip}
    cfg = resolve_config("dlds", "reach-v3", 0, 1000, over)
    ppo = PPOSettings.of(cfg)  # 2 epochs of one minibatch: two optimiser steps
    settings = LossSettings.of(ppo, per_step=True)
    batch = _batch(cfg["rollout"])
    runs = []
    for compiled in (False, True):
        policy = build_policy(RunSettings.of(cfg))
        opt = make_optimizer(policy, cfg["learning_rate"], cfg["lds_learning_rate"], grad_clip)
        before = opt.flat.clone()
        step = CompiledMinibatchStep(policy, opt, settings, 0.5) if compiled else None
        generator = torch.Generator().manual_seed(0)
        stats = ppo_update(policy, opt, batch, ppo, settings, generator, step)
        runs.append((torch.tensor(list(stats.values())), opt.flat - before, opt.steps))
    (eager_stats, eager_moved, eager_steps), (stats, moved, steps) = runs
    assert steps == eager_steps == 2
    assert eager_moved.abs().max() > 1e-4  # the step moved the parameters
    torch.testing.assert_close(stats, eager_stats, rtol=1e-4, atol=1e-6)
    torch.testing.assert_close(moved, eager_moved, rtol=1e-3, atol=2e-6)


def _demo_term(k: int, size: int = 16) -> DemoTerm:
    gen = torch.Generator().manual_seed(1)
    data = CloningData(
        obs=np.zeros((size, OBS_DIM)),
        hand=torch.randn(size, 3, generator=gen) * 0.1,
        step=torch.arange(size, dtype=torch.float32) * 5,
        targets=torch.rand(size, k, 4, generator=gen) * 2 - 1,
        mask=torch.ones(size, k),
    )
    return DemoTerm(data, torch.randn(size, OBS_DIM, generator=gen), weight=0.5)


@pytest.mark.slow
@needs_compiler
@pytest.mark.parametrize("held", [False, True])
def test_the_demo_terms_and_held_parameters_compile_to_the_eager_step(held):
    """With the demo term and the anchor term in the loss, compiled equals eager; parameters
    on hold (a demo-seeded run's critic warm-up) stay put in both while their Adam moments
    move."""
    cfg = resolve_config("dlds", "reach-v3", 0, 1000, {"epochs": 2, "minibatches": 1})
    ppo = PPOSettings.of(cfg)
    settings = LossSettings.of(ppo, per_step=True)
    batch = _batch(cfg["rollout"])
    batch.anchor = torch.randn(batch.actions.shape, generator=torch.Generator().manual_seed(2))
    runs = []
    for compiled in (False, True):
        policy = build_policy(RunSettings.of(cfg))
        opt = make_optimizer(policy, cfg["learning_rate"], cfg["lds_learning_rate"])
        critic = {id(p) for p in policy.critic.parameters()}
        actor = [p for p in policy.parameters() if id(p) not in critic]
        opt.hold(actor if held else None)
        before = [p.detach().clone() for p in actor]
        step = CompiledMinibatchStep(policy, opt, settings, 0.5) if compiled else None
        generator = torch.Generator().manual_seed(0)
        demo = _demo_term(5)
        seeded = SeededUpdate(demo, anchor_weight=1)
        stats = ppo_update(policy, opt, batch, ppo, settings, generator, step, seeded)
        moved = max(float((p - b).abs().max()) for p, b in zip(actor, before, strict=True))
        runs.append((torch.tensor(list(stats.values())), opt.flat.clone(), moved, opt.exp_avg))
    (eager_stats, eager_flat, eager_moved, moments), (stats, flat, moved, _) = runs
    torch.testing.assert_close(stats, eager_stats, rtol=1e-4, atol=1e-6)
    torch.testing.assert_close(flat, eager_flat, rtol=1e-3, atol=2e-6)
    if held:
        assert eager_moved == moved == 0.0 and moments.abs().max() > 0
    else:
        assert eager_moved > 1e-4


@pytest.mark.slow
@needs_compiler
def test_a_compiled_run_is_deterministic_across_processes_and_resumes(tmp_path):
    """Run a: 2 iterations in one process; run b: 1 iteration, then resumed to 2."""
    for name, budgets in (("a", ["1000"]), ("b", ["500", "1000"])):
        for steps in budgets:
            res = dldsctl(
                *("run", "--algo", "dlds", "--task", "reach-v2", "--seed", "1", "--steps", steps),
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
