"""Fair comparisons by construction: within a profile of experiments.yaml every fig2 algorithm
makes the same Adam steps over minibatches of the same number of env steps, and starts from
the same marginal action noise."""

from __future__ import annotations

import math

import pytest
import yaml

from dldsctl.figures import DEFAULT_FILE
from dldsctl.figures.spec import expand, load, resolve_figure
from dldsctl.training.trainer import Trainer, build_policy

PROFILES = list(yaml.safe_load(DEFAULT_FILE.read_text())["profiles"])


def _fig2_configs(profile: str, tmp_path) -> list[dict]:
    """Seed 0 of every fig2 algorithm on the profile's first task, one iteration's budget."""
    figure = resolve_figure(load(), "fig2", profile)
    first = figure.tasks[0]
    cfgs = [cfg for cfg, _ in expand(figure, profile, tmp_path) if cfg["task"] == first]
    return [c for c in cfgs if c["seed"] == 0]


def _update_settings(cfg: dict) -> tuple:
    keys = ("batch_size", "num_envs", "episode_length", "epochs", "minibatches")
    return tuple(cfg[k] for k in (*keys, "minibatch_size", "minibatch_unit"))


@pytest.mark.slow
def test_one_iteration_makes_the_same_adam_steps_for_every_fig2_algorithm(tmp_path):
    """A real iteration of each algorithm (compile off: it changes rounding, not the count),
    once per distinct set of update settings among the profiles."""
    seen: set[tuple] = set()
    for profile in PROFILES:
        cfgs = _fig2_configs(profile, tmp_path)
        settings = {_update_settings(c) for c in cfgs}
        assert len(settings) == 1, f"{profile}: fig2's algorithms differ in update settings"
        if settings <= seen:
            continue
        seen |= settings
        steps = {}
        for cfg in cfgs:
            trainer = Trainer({**cfg, "compile": False, "total_steps": cfg["batch_size"]})
            try:
                row = trainer.iteration()
            finally:
                trainer.close()
            steps[cfg["algo"]] = row["optimizer_steps"]
        assert len(set(steps.values())) == 1, f"{profile}: Adam steps {steps}"
        assert min(steps.values()) > 0


def test_minibatches_of_k_step_decisions_hold_the_same_env_steps():
    """minibatch_size counts env steps: 1,000 five-step decisions make PPO's 78 minibatches
    (5,000 // 64), of 12 decisions (60 actions); as decisions (runs stored before) they made 15."""
    figure = resolve_figure(load(), "fig2", "headline-standard")
    cfgs = {cfg["algo"]: cfg for cfg, _ in expand(figure, "headline-standard", DEFAULT_FILE)}
    from dldsctl.training.settings import PPOSettings

    ppo = PPOSettings.of(cfgs["ppo"])
    dlds = PPOSettings.of(cfgs["dlds"])
    assert ppo.minibatch_shape(5000, 5000) == (78, 64)
    assert dlds.minibatch_shape(1000, 5000) == (78, 12)
    old = PPOSettings.of({**cfgs["dlds"], "minibatch_unit": "decisions"})
    assert old.minibatch_shape(1000, 5000) == (15, 64)


@pytest.mark.parametrize("profile", PROFILES)
def test_every_fig2_algorithm_starts_at_the_same_marginal_noise(profile, tmp_path):
    """Under each profile whose runs were made with equal starting noise (no ``init_noise``
    default), every algorithm's actions start at std exp(init_log_std), per-step and shared
    parts combined; a profile that keeps the older noise says so in its ``defaults``."""
    cfgs = _fig2_configs(profile, tmp_path)
    stds = {c["algo"]: build_policy(c).action_std() for c in cfgs}
    legacy = {c.get("init_noise") for c in cfgs} == {"per-step", None}
    if legacy:
        assert stds["dlds"] == pytest.approx(math.sqrt(2) * stds["ppo"])
        return
    for algo, std in stds.items():
        assert std == pytest.approx(math.exp(cfgs[0]["init_log_std"]), rel=1e-6), algo
