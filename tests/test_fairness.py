"""Fair comparisons by construction: within a profile of experiments.yaml every fig2 algorithm
makes the same Adam steps over minibatches of the same number of env steps, and starts from
the same marginal action noise."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from dldsctl.figures import DEFAULT_FILE
from dldsctl.figures.spec import expand, load, resolve_figure
from dldsctl.training.policies.build import build_policy
from dldsctl.training.settings import RunSettings
from dldsctl.training.trainer import Trainer

PROFILES = list(yaml.safe_load(DEFAULT_FILE.read_text())["profiles"])


def _fig2_configs(profile: str, tmp_path) -> list[dict]:
    """Seed 0 of every fig2 algorithm on the profile's first task, one iteration's budget."""
    figure = resolve_figure(load(), "fig2", profile)
    first = figure.tasks[0]
    cfgs = [cfg for cfg, _ in expand(figure, tmp_path) if cfg["task"] == first]
    return [c for c in cfgs if c["seed"] == 0]


def _update_settings(cfg: dict) -> tuple:
    keys = ("batch_size", "num_envs", "episode_length", "epochs", "minibatches")
    return tuple(cfg[k] for k in (*keys, "minibatch_size", "minibatch_unit"))


@pytest.mark.slow
def test_one_iteration_makes_the_same_adam_steps_for_every_fig2_algorithm(tmp_path):
    """A real iteration of each algorithm, once per distinct set of update settings among the
    profiles. Compile off: it changes rounding, not the count. One epoch: every epoch walks the
    same minibatches, and only a demo-seeded run (``demo_target_kl``) may stop an epoch early,
    which no fig2 run is."""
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
            assert not cfg.get("demos"), f"{profile}: a fig2 run is demo-seeded"
            one_epoch = {**cfg, "compile": False, "total_steps": cfg["batch_size"], "epochs": 1}
            one_epoch["eval_every"] = 0  # the count is the update's; no evaluation
            trainer = Trainer(RunSettings.of(one_epoch))
            try:
                row = trainer.iteration()
            finally:
                trainer.close()
            steps[cfg["algo"]] = row["optimizer_steps"] * cfg["epochs"]
        assert len(set(steps.values())) == 1, f"{profile}: Adam steps {steps}"
        assert min(steps.values()) > 0


def test_minibatches_of_k_step_decisions_hold_the_same_env_steps():
    """minibatch_size counts env steps: 1,000 five-step decisions make PPO's 78 minibatches
    (5,000 // 64), of 12 decisions (60 actions); as decisions (runs stored before) they made 15."""
    figure = resolve_figure(load(), "fig2", "headline-standard")
    cfgs = {cfg["algo"]: cfg for cfg, _ in expand(figure, DEFAULT_FILE)}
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
    stds = {c["algo"]: build_policy(RunSettings.of(c)).action_std() for c in cfgs}
    legacy = {c.get("init_noise") for c in cfgs} == {"per-step", None}
    if legacy:
        assert stds["dlds"] == pytest.approx(math.sqrt(2) * stds["ppo"])
        return
    for algo, std in stds.items():
        assert std == pytest.approx(math.exp(cfgs[0]["init_log_std"]), rel=1e-6), algo


@pytest.mark.slow
def test_a_fixed_goal_run_trains_and_evaluates_on_its_seeds_one_variation():
    """``goals: fixed``: every reset of training and of the periodic evaluation is on one
    variation, the same for every algorithm of the seed; ``variations`` draws them."""
    from dldsctl.env.metaworld import fixed_goal
    from dldsctl.storage.config import resolve_config

    for seed in (0, 3):
        cfgs = [
            resolve_config(a, "reach-v3", seed, 1000, {"goals": "fixed", "num_envs": 2})
            for a in ("ppo", "dlds")
        ]
        goals = set()
        for cfg in cfgs:
            trainer = Trainer(RunSettings.of(cfg))
            try:
                trainer.maybe_evaluate()  # builds the evaluation envs at the last iteration
                trainer.done_iterations = 1
                trainer.maybe_evaluate()
                batches = [trainer.envs, trainer.eval_envs]
                goals |= {b.variation(i, e) for b in batches for i in range(2) for e in range(9)}
            finally:
                trainer.close()
        assert goals == {fixed_goal(seed)}
    assert len({fixed_goal(s) for s in range(20)}) > 5  # seeds get different variations
    drawn = Trainer(RunSettings.of(resolve_config("ppo", "reach-v3", 0, 1000, {"num_envs": 2})))
    assert len({drawn.envs.variation(i, e) for i in range(2) for e in range(10)}) > 5
    drawn.close()


def test_final_success_counts_only_the_last_step():
    """An episode whose success flag comes and goes counts for success_rate (any step) and
    for final_success_rate only if it holds at the episode's last step."""
    from dldsctl.env.metaworld import EnvBatch
    from dldsctl.training.sampler import Episode, collect_round

    class Flickering(EnvBatch):
        def step(self, actions):
            obs, rewards, _ = super().step(actions)
            self.t = getattr(self, "t", 0) + 1
            return obs, rewards, np.array([self.t == 5, self.t == 10])

    import torch

    from dldsctl.storage.config import resolve_config

    torch.manual_seed(0)
    policy = build_policy(RunSettings.of(resolve_config("ppo", "reach-v3", 0, 1000, {})))
    envs = Flickering("reach-v3", 2, 0)
    rnd = collect_round(envs, policy, None, Episode(0, 10, 0.99))
    envs.close()
    assert rnd.success.tolist() == [True, True]
    assert rnd.final_success.tolist() == [False, True]


def test_the_expert_reference_is_computed_once_per_protocol_and_kept(tmp_path):
    from dldsctl.storage.config import resolve_config
    from dldsctl.storage.references import reference_path, reference_return

    fixed = RunSettings.of(resolve_config("dlds", "reach-v3", 1, 1000, {"goals": "fixed"}))
    drawn = RunSettings.of(resolve_config("dlds", "reach-v3", 1, 1000, {}))
    a = reference_return(tmp_path, fixed)
    assert reference_path(tmp_path, fixed).is_file()
    assert reference_path(tmp_path, fixed) != reference_path(tmp_path, drawn)
    assert 100 < a < 1000  # the expert reaches: dense reward near 10 a step
    path = reference_path(tmp_path, fixed)
    path.write_text(path.read_text().replace(str(a), "123.5"))
    assert reference_return(tmp_path, fixed) == 123.5  # read from the store, not recomputed
    path.write_text("{not json")
    assert reference_return(tmp_path, fixed) == a  # a damaged cache is computed again


def test_threshold_verdicts_name_where_a_claim_flips():
    from dldsctl.figures.statistics import TAUS, threshold_verdicts

    ref = np.where(TAUS < 0.5, 0.8, 0.1)
    points = {"ref": ref, "flat": np.full(len(TAUS), 0.3), "same": ref.copy()}
    flat, same = threshold_verdicts(points, "ref")
    assert (flat.ahead, flat.behind, flat.level) == (20, 21, 0)
    assert flat.flips == [0.5]
    assert (same.ahead, same.behind, same.flips) == (0, 0, [])


@pytest.mark.slow
def test_a_run_stored_before_the_new_columns_resumes_with_them_empty(tmp_path):
    """A metrics.csv of the 18 older columns: extending the run keeps its rows (the new cells
    empty) and writes the new columns from the next iteration on."""
    import csv

    from helpers import TINY, dldsctl

    from dldsctl.storage.metrics_row import header

    args = ["run", "--algo", "ppo", "--task", "reach", "--results", str(tmp_path), *TINY]
    assert dldsctl(*args, "--steps", "500").returncode == 0
    path = next(tmp_path.rglob("metrics.csv"))
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, header(1), extrasaction="ignore", lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
    (path.parent / "done").write_text("1 iterations\n")  # as runs of that time recorded it
    res = dldsctl(*args, "--steps", "1000")
    assert res.returncode == 0, res.stderr
    with open(path, newline="") as f:
        extended = list(csv.DictReader(f))
    # cumulative over the run (the checkpoint's Adam counter): 33 minibatches × 10 epochs a time
    assert [r["optimizer_steps"] for r in extended] == ["", "660"]
    assert extended[0]["success_rate"] == rows[0]["success_rate"]


@pytest.mark.slow
def test_a_run_made_before_a_default_changed_is_stale_not_done(tmp_path):
    """A finished dlds run whose config.yaml predates init_noise (it reads as per-step) is
    not the run the same command asks for now: `run` refuses it in one line and leaves it as
    it was, and `reproduce --dry-run` lists it as stale, to be moved away."""
    from helpers import TINY, dldsctl, finished_before_config_digests, one_run_spec

    args = ["run", "--algo", "dlds", "--task", "reach", "--steps", "500", *TINY]
    assert dldsctl(*args, "--results", str(tmp_path)).returncode == 0
    config = next(tmp_path.rglob("config.yaml"))
    config.write_text(
        "".join(ln for ln in config.read_text().splitlines(True) if "init_noise" not in ln)
    )
    finished_before_config_digests(config.parent)
    before = (config.parent / "metrics.csv").read_text()
    res = dldsctl(*args, "--results", str(tmp_path))
    assert res.returncode != 0
    assert "other init_noise" in res.stdout + res.stderr
    assert (config.parent / "metrics.csv").read_text() == before
    assert (config.parent / "done").exists()
    spec = one_run_spec(tmp_path / "spec.yaml", "dlds", "default", 500)
    dry = ["reproduce", "one", "--dry-run", "--spec", str(spec)]
    res = dldsctl(*dry, "--results", str(tmp_path))
    assert res.returncode == 0, res.stderr
    assert "│ stale" in res.stdout and "1 of them are stale" in res.stdout, res.stdout


def test_every_variant_of_the_ablations_makes_the_same_adam_steps(tmp_path):
    """Under `ablations` (and so headline-standard, whose runs it shares) every variant of
    every figure a claim reads, O-LDS, n and k included, makes the same Adam steps an
    iteration over minibatches of the same env steps, and all runs have the same budget."""
    from dldsctl.figures.claim_spec import load_claims
    from dldsctl.training.settings import PPOSettings

    doc = load()
    figures = {c.figure for c in load_claims(doc, DEFAULT_FILE)} | {"rollout-vs-ppo"}
    steps, budgets = {}, set()
    for name in sorted(figures):
        figure = resolve_figure(doc, name, "ablations")
        for cfg, _ in expand(figure, tmp_path):
            k = cfg.get("rollout", 1)
            count, _ = PPOSettings.of(cfg).minibatch_shape(
                cfg["batch_size"] // k, cfg["batch_size"]
            )
            steps[(name, cfg["variant"])] = cfg["epochs"] * count
            budgets.add(cfg["total_steps"])
    assert len(set(steps.values())) == 1, steps
    assert budgets == {300_000}
