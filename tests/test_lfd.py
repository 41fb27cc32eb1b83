"""Learning from demonstration feeding RL: demo files, the rollout fit, demo-seeded runs."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import yaml
from helpers import (
    TINY,
    TINY_PPO,
    dldsctl,
    finished_before_config_digests,
    metrics_without_clock,
    tiny_run,
)

from dldsctl.env.metaworld import HAND, POSITIONS, EnvBatch, Stream
from dldsctl.errors import UsageError
from dldsctl.lfd.demos import DemoSet, record_demos, spread_variations
from dldsctl.lfd.fitting import extract
from dldsctl.storage.config import resolve_config
from dldsctl.storage.config_file import read_config
from dldsctl.training.cloning import clone, cloning_data, scaling, shifted
from dldsctl.training.policies.build import build_policy
from dldsctl.training.ppo import DemoTerm
from dldsctl.training.sampler import Episode, RunningNorm, collect_round
from dldsctl.training.seeding import fit_demo_units, seed_units
from dldsctl.training.selection import Score, best, score, selection_envs
from dldsctl.training.settings import RunSettings
from dldsctl.training.trainer import Trainer


@pytest.fixture(scope="module")
def assembly_demos() -> DemoSet:
    return record_demos("assembly-v3", seed=0, episodes=10, steps=100)


def test_demos_hold_what_rl_needs_on_goal_variations_that_cover_the_task(assembly_demos):
    d = assembly_demos
    assert d.obs.shape == (10, 101, 39) and d.actions.shape == (10, 100, 4)
    assert d.rewards.shape == d.success.shape == (10, 100)
    assert np.abs(d.actions).max() <= 1.0
    assert all(s is not None and s <= 100 for s in d.success_steps())  # the expert solves it
    # ten distinct goal variations, spread: no variation of the 50 is as far from all of them
    # as one is from ten drawn from the demo stream
    starts = d.obs[:, 0, 36:39]  # each demo's goal (assembly varies the peg, not the nut)
    assert len({tuple(p) for p in starts.round(6)}) == 10
    drawn = record_demos("assembly-v3", seed=0, episodes=10, steps=1, goals="random")
    stream = EnvBatch("assembly-v3", 1, 0, stream=Stream.DEMOS)
    np.testing.assert_array_equal(drawn.obs[3, 0], stream.reset(3)[0])  # the stream's draws
    every = np.stack([stream.reset(0, [j])[0, 36:39] for j in range(len(stream.tasks))])

    def gap(chosen: np.ndarray) -> float:  # the farthest any variation is from the chosen
        return np.linalg.norm(every[:, None] - chosen[None], axis=-1).min(1).max()

    assert gap(starts) < gap(drawn.obs[:, 0, 36:39])


def test_spread_variations_cover_greedily_and_repeat_past_all():
    points = np.array([[0.0], [1.0], [2.0], [10.0]])  # mean 3.25: 2.0 is nearest
    assert spread_variations(points, 3) == [2, 3, 0]
    assert spread_variations(points, 6) == [2, 3, 0, 1, 2, 3]


def test_rollout_fit_halves_the_open_loop_error_at_a_similar_one_step_error(assembly_demos):
    hand = list(assembly_demos.hand)
    one = extract(hand, "demos", 3, "equal", 200, 1.0, loss="one-step")
    roll = extract(hand, "demos", 3, "equal", 200, 1.0, loss="rollout")
    assert roll.total_rollout_mse() <= 0.5 * one.total_rollout_mse()
    assert roll.total_one_step_mse() <= 1.5 * one.total_one_step_mse()
    # jointly: one unit per segment, each demo's segment with its own goal
    assert roll.units[0].goals.shape == (10, 3)
    np.testing.assert_allclose(roll.units[2].goals, assembly_demos.hand[:, -1])


def test_seeding_gives_the_policy_the_units_of_the_fit(assembly_demos):
    cfg = resolve_config("dlds", "assembly-v2", 0, 5000, {})
    policy = build_policy(RunSettings.of(cfg))
    fits = seed_units(policy, assembly_demos)
    expected = fit_demo_units(assembly_demos, 3)
    r = policy.lds_matrices().detach().numpy()
    for j in range(3):
        np.testing.assert_allclose(r[j], fits[j].r, atol=1e-6)
        np.testing.assert_allclose(r[j], expected[j].r, atol=1e-6)  # the fit is deterministic
    # Eq. 15 segments: unit j covers steps j·T/n … (j+1)·T/n
    assert [(f.start, f.end) for f in fits] == [(0, 34), (34, 67), (67, 100)]


@pytest.mark.slow
def test_seeded_units_move_the_hand_as_the_fit_whatever_the_euler_step(assembly_demos):
    """A policy of Euler step dt moves the hand by dt · R (y − g) an env step: seeded, its R is
    the fit's R / dt; a dt too small for the fitted eigenvalues is one line."""
    fits = fit_demo_units(assembly_demos, 3)
    policy = build_policy(
        RunSettings.of(resolve_config("dlds", "assembly-v2", 0, 5000, {"dt": 2.0}))
    )
    seed_units(policy, assembly_demos)
    r = policy.lds_matrices().detach().numpy()
    for j in range(3):
        np.testing.assert_allclose(2.0 * r[j], fits[j].r, rtol=1e-5, atol=1e-6)  # float32
    small = build_policy(
        RunSettings.of(resolve_config("dlds", "assembly-v2", 0, 5000, {"dt": 0.01}))
    )
    with pytest.raises(UsageError, match="dt=0.01: the demos' units contract by up to"):
        seed_units(small, assembly_demos)


@pytest.mark.slow
def test_a_cloned_dlds_policy_does_what_the_expert_does(assembly_demos):
    """The mean of a cloned dLDS policy stays within 0.15 of the expert's actions (RMS over the
    demo states; a full action is 1, i.e. 1 cm of hand motion per step; before cloning the
    error is the expert's own action size, ~0.7), and, acting on it, assembles on goals it
    never saw."""
    cfg = resolve_config("dlds", "assembly-v2", 0, 5000, {})
    policy = build_policy(RunSettings.of(cfg))
    seed_units(policy, assembly_demos)
    data = cloning_data(assembly_demos, policy.rollout)
    norm = RunningNorm(39)
    norm.update(data.obs)
    obs = torch.as_tensor(norm(data.obs), dtype=torch.float32)

    def rms() -> float:
        with torch.no_grad():
            err = (policy.mean_actions(obs, data.hand, data.step) - data.targets) ** 2
        return float(((err.sum(-1) * data.mask).sum() / (4 * data.mask.sum())).sqrt())

    before = rms()
    clone(policy, data, norm, epochs=50, shift=0.0, seed=0)
    assert before > 0.5 and rms() < 0.15
    envs = EnvBatch("assembly-v3", 10, 0, stream=Stream.EVALUATION)
    mean_actions = Episode(0, 100, 0.99, deterministic=True, update_norm=False)
    rnd = collect_round(envs, policy, norm, mean_actions)
    assert rnd.success.mean() >= 0.7


def test_shifted_demo_samples_move_every_position_together_and_nothing_else(assembly_demos):
    raw = assembly_demos.obs[:, 5]  # (10, 39): step 5 of every demo
    offsets = np.random.default_rng(0).uniform(-0.15, 0.15, (10, 2))
    moved = shifted(raw, offsets)
    present = [p for p in POSITIONS if np.abs(raw[:, p : p + 3]).sum() > 0]
    assert 0 in present and 36 in present  # the hand and the goal
    for p in POSITIONS:
        expected = raw[:, p : p + 2] + (offsets if p in present else 0)
        np.testing.assert_array_equal(moved[:, p : p + 2], expected)
        np.testing.assert_array_equal(moved[:, p + 2], raw[:, p + 2])  # z stays
    rest = [i for i in range(39) if not any(p <= i < p + 2 for p in POSITIONS)]
    np.testing.assert_array_equal(moved[:, rest], raw[:, rest])  # quaternions, gripper, z
    # relative geometry (what the expert's actions depend on) is unchanged
    np.testing.assert_allclose(moved[:, 36:39] - moved[:, HAND], raw[:, 36:39] - raw[:, HAND])


def test_a_shifted_demo_term_draws_the_same_samples_moved(assembly_demos):
    """``demo_shift``: the demo term's draw is the plain draw with every position moved by one
    offset per sample (the hand with it), the expert's actions and their mask unchanged."""
    data = cloning_data(assembly_demos, 5)
    obs = torch.as_tensor(data.obs, dtype=torch.float32)
    plain = DemoTerm(data, obs, 1.0).draw(64, torch.Generator().manual_seed(0))
    moved = DemoTerm(data, obs, 1.0, 0.15, lambda raw: raw).draw(
        64, torch.Generator().manual_seed(0)
    )
    offset = moved[1] - plain[1]  # the hand
    assert offset[:, :2].abs().max() <= 0.15 + 1e-6 and offset[:, :2].abs().min() > 0
    assert offset[:, 2].abs().max() < 1e-6
    goal_from_hand = [d[0][:, 36:39] - d[1] for d in (plain, moved)]
    torch.testing.assert_close(*goal_from_hand)
    for a, b in zip(plain[2:], moved[2:], strict=True):  # steps, actions, mask, weight
        assert torch.equal(a, b)


def cloned_success(cfg: dict, demos: DemoSet, episodes: int = 20) -> float:
    """Deterministic success of the policy a demo-seeded trainer starts PPO with."""
    trainer = Trainer(RunSettings.of(cfg), demos, fresh=True)
    rounds = [
        collect_round(
            trainer.envs, trainer.policy, trainer.norm, Episode(e, 100, 0.99, True, False)
        )
        for e in range(episodes // cfg["num_envs"])
    ]
    trainer.close()
    return float(np.concatenate([r.success for r in rounds]).mean())


@pytest.mark.slow
def test_shifted_or_spread_demos_generalise_to_goals_the_demos_do_not_show(assembly_demos):
    """10 demos drawn at random show 10 goal variations; cloned as recorded for 200 epochs,
    the dLDS policy succeeds on fewer than half of 20 new ones (it fits the 10), cloned from
    shifted copies (bc_shift 0.15) on at least 0.8. 10 demos spread over the variations (the
    default) give at least 0.7 as recorded. Measured on 40: 0.42, 0.90 and 0.82."""
    drawn = record_demos("assembly-v3", seed=0, episodes=10, steps=100, goals="random")
    base = {"demos": 10, "bc_epochs": 200, "bc_candidates": 1}
    plain = resolve_config("dlds", "assembly-v2", 0, 5000, {**base, "bc_shift": 0.0})
    moved = resolve_config("dlds", "assembly-v2", 0, 5000, {**base, "bc_shift": 0.15})
    assert cloned_success(plain, drawn) < 0.5
    assert cloned_success(moved, drawn) >= 0.8
    assert cloned_success(plain, assembly_demos) >= 0.7


@pytest.mark.slow
def test_a_demo_seeded_run_goes_on_with_the_clone_that_succeeds_most(assembly_demos):
    """Clones of the same demos differ (measured on assembly: 0.03 to 1.0 on new goals). With
    3 candidates the run's policy is the one whose selection episodes (20 asked for) succeed
    most, and it scores there what demos.json says; the first candidate is the run of one
    candidate."""
    base = {"demos": 10, "bc_epochs": 50, "selection_episodes": 20}
    cfg = resolve_config("dlds", "assembly-v2", 0, 5000, {**base, "bc_candidates": 3})
    trainer = Trainer(RunSettings.of(cfg), assembly_demos, fresh=True)
    picked = trainer.demo_report["selection"]
    assert picked["episodes_per_candidate"] == 20
    scores = [
        Score(*pair) for pair in zip(picked["success"], picked["average_return"], strict=True)
    ]
    assert len({s.average_return for s in scores}) == 3  # three different clones
    assert picked["chosen"] == best(scores)
    envs = selection_envs("assembly-v3", 0, 10, 20, "fast")
    again = score(trainer.policy, trainer.norm, envs, 20, 100)
    assert again == scores[picked["chosen"]]
    single = Trainer(RunSettings.of({**cfg, "bc_candidates": 1}), assembly_demos, fresh=True)
    assert "selection" not in single.demo_report
    assert score(single.policy, single.norm, envs, 20, 100) == scores[0]
    # sampled actions: the same draws for the same noise seed, the run's own generator
    # untouched, and a policy at noise std 1 returns less than its mean action does
    generator = torch.get_rng_state()
    noisy = score(single.policy, single.norm, envs, 20, 100, noise_seed=7)
    assert torch.equal(torch.get_rng_state(), generator)
    assert score(single.policy, single.norm, envs, 20, 100, noise_seed=7) == noisy
    with torch.no_grad():
        single.policy.log_std.zero_()
        single.policy.shared_log_std.zero_()
    loud = score(single.policy, single.norm, envs, 20, 100, noise_seed=7)
    assert loud.average_return < scores[0].average_return
    for t in (trainer, single):
        t.close()
    envs.close()
    # most successes first, then the higher return, then the first of equals
    assert best([Score(0.5, 10.0), Score(0.7, 1.0), Score(0.7, 5.0), Score(0.7, 5.0)]) == 2


@pytest.mark.slow
def test_the_anchor_holds_the_actor_near_the_policy_ppo_started_from(assembly_demos):
    """demo_anchor: the same first PPO update (the same clone, the same batch) moves the
    actor's means on the demo states less the larger the anchor's weight, and the reference
    is the clone, untouched by the update."""
    free = {"critic_warmup": 0, "demo_coef": 0.0, "demo_target_kl": 0.0, "demo_lr_scale": 1.0}
    base = {"demos": 10, "bc_epochs": 20, "bc_candidates": 1, "batch_size": 1000, **free}
    moved_by = {}
    for weight in (0.0, 100.0):
        cfg = resolve_config("dlds", "assembly-v2", 0, 1000, {**base, "demo_anchor": weight})
        trainer = Trainer(RunSettings.of(cfg), assembly_demos, fresh=True)
        data = trainer.cloning
        obs = torch.as_tensor(scaling(trainer.norm)(data.obs), dtype=torch.float32)
        hand, step = data.hand, data.step
        with torch.no_grad():
            start = trainer.policy.mean_actions(obs, hand, step)
        trainer.iteration()
        with torch.no_grad():
            after = trainer.policy.mean_actions(obs, hand, step)
            if weight:
                assert torch.equal(trainer.reference.mean_actions(obs, hand, step), start)
                assert trainer.state_dict()["reference"] is not None
            else:
                assert trainer.reference is None
        moved_by[weight] = float(((after - start) ** 2).mean())
        trainer.close()
    assert 0 < moved_by[100.0] < 0.1 * moved_by[0.0]


@pytest.mark.slow
def test_demo_keys_change_no_run_from_scratch(tmp_path):
    """Without demos the demo keys name no variant and do not tell runs apart: a run stored
    before bc_shift existed (read as 0, with bc_epochs 50) is the run of today's defaults."""
    assert resolve_config("ppo", "reach-v2", 0, 500, {"bc_shift": 0.3})["variant"] == "ppo"
    with_demos = resolve_config("ppo", "reach-v2", 0, 500, {"demos": 2, "bc_shift": 0.3})
    assert with_demos["variant"] == "ppo_bc_shift=0.3_demos=2"
    first = tiny_run(tmp_path, "--algo ppo --task reach-v2 --steps 500")
    assert first.returncode == 0, first.stderr
    run_dir = next(tmp_path.rglob("config.yaml")).parent
    assert run_dir.parent.name == TINY_PPO
    stored = yaml.safe_load((run_dir / "config.yaml").read_text())
    del stored["bc_shift"]
    stored["bc_epochs"] = 50
    (run_dir / "config.yaml").write_text(yaml.safe_dump(stored))
    finished_before_config_digests(run_dir)
    assert read_config(run_dir)["bc_shift"] == 0.0
    again = tiny_run(tmp_path, "--algo ppo --task reach-v2 --steps 500 --set bc_epochs=7")
    assert again.returncode == 0, again.stderr
    assert "already done, skipped" in again.stdout


DEMO_RUN = ["--set", "demos=2", "--set", "bc_epochs=3", "--set", "critic_warmup=1", *TINY]


@pytest.mark.slow
def test_a_demo_seeded_run_keeps_its_demos_resumes_and_reruns_exactly(tmp_path):
    """With the anchor on, whose reference policy the checkpoint keeps, and clones chosen in
    episodes that sample their actions (noise draws of their own)."""
    anchored = ["--set", "demo_anchor=1", "--set", "selection_noise=true"]
    args = ["run", "--algo", "dlds", "--task", "assembly-v2", *DEMO_RUN, *anchored]
    full = dldsctl(*args, "--steps", "1500", "--results", str(tmp_path / "full"))
    assert full.returncode == 0, full.stderr
    run_dir = next((tmp_path / "full").rglob("metrics.csv")).parent
    assert run_dir.parent.name.startswith("dlds_") and "demos=2" in run_dir.parent.name
    report = json.loads((run_dir / "demos.json").read_text())
    assert report["episodes"] == 2 and len(report["units"]) == 3
    assert len(report["selection"]["success"]) == 4  # bc_candidates' default
    assert report["selection"]["sampled_actions"] is True
    assert np.load(run_dir / "demos.npz")["actions"].shape == (2, 100, 4)
    # stopped after 2 iterations and resumed: the same CSV as one uninterrupted run
    part = dldsctl(*args, "--steps", "1000", "--results", str(tmp_path / "cut"))
    assert part.returncode == 0, part.stderr
    more = dldsctl(*args, "--steps", "1500", "--results", str(tmp_path / "cut"))
    assert more.returncode == 0, more.stderr
    cut = next((tmp_path / "cut").rglob("metrics.csv"))
    assert metrics_without_clock(cut) == metrics_without_clock(run_dir / "metrics.csv")
    again = dldsctl("run", "--from", str(run_dir), "--results", str(tmp_path / "again"))
    assert again.returncode == 0, again.stderr
    rerun = next((tmp_path / "again").rglob("metrics.csv"))
    assert metrics_without_clock(rerun) == metrics_without_clock(run_dir / "metrics.csv")


@pytest.mark.slow
def test_a_demo_file_trains_and_reruns_from_its_run(tmp_path):
    demo = tmp_path / "d.npz"
    made = dldsctl("demo", "--task", "reach-v2", "--episodes", "2", "--out", str(demo))
    assert made.returncode == 0, made.stderr
    args = ["run", "--algo", "ppo", "--task", "reach-v2", "--steps", "1000", "--demos", str(demo)]
    first = dldsctl(*args, *DEMO_RUN[2:], "--results", str(tmp_path / "a"))
    assert first.returncode == 0, first.stderr
    run_dir = next((tmp_path / "a").rglob("metrics.csv")).parent
    assert (run_dir / "demos.npz").read_bytes() == demo.read_bytes()
    again = dldsctl("run", "--from", str(run_dir), "--results", str(tmp_path / "b"))
    assert again.returncode == 0, again.stderr
    rerun = next((tmp_path / "b").rglob("metrics.csv"))
    assert metrics_without_clock(rerun) == metrics_without_clock(run_dir / "metrics.csv")


def _demo_file(tmp_path, name: str, **changes) -> str:
    base = record_demos("reach-v3", 0, 1, 100)
    arrays = dict(
        task=np.array("reach-v3"),
        obs=base.obs,
        actions=base.actions,
        rewards=base.rewards,
        success=base.success,
    )
    arrays.update(changes)
    arrays = {k: v for k, v in arrays.items() if v is not None}
    path = tmp_path / name
    np.savez(path, **arrays)
    return str(path)


@pytest.mark.slow
def test_bad_demo_input_is_one_line_exit_2(tmp_path):
    run = ["run", "--algo", "dlds", "--steps", "1000", "--results", str(tmp_path / "r")]
    nan_obs = record_demos("reach-v3", 0, 1, 100).obs.copy()
    nan_obs[0, 5, 3] = np.nan
    cases = [
        (["--task", "reach-v2", "--set", "demos=0"], "demos must be at least 1"),
        (["--task", "reach-v2", "--set", "demos=-2"], "demos must be at least 1"),
        (["--task", "push-v2", "--demos", _demo_file(tmp_path, "a.npz")], "demos of reach-v3"),
        (
            ["--task", "reach-v2", "--demos", _demo_file(tmp_path, "b.npz", obs=nan_obs[..., :20])],
            "obs must be",
        ),
        (["--task", "reach", "--demos", _demo_file(tmp_path, "c.npz", actions=None)], "actions"),
        (["--task", "reach", "--demos", _demo_file(tmp_path, "d.npz", obs=nan_obs)], "NaN"),
        (["--task", "reach", "--set", "demo_file=abc"], "--demos FILE"),
        (["--task", "reach", "--set", "demos=2", "--set", "demo_goals=far"], "demo_goals must"),
    ]
    for extra, message in cases:
        r = dldsctl(*run, *extra)
        assert r.returncode == 2, (extra, r.stdout, r.stderr)
        out = (r.stdout + r.stderr).strip()
        assert message in out and "Traceback" not in out, (extra, out)
        assert len(out.splitlines()) == 1, out
    assert not list((tmp_path / "r").rglob("config.yaml"))


@pytest.mark.slow
def test_extract_reads_a_demo_record_and_reports_both_errors(tmp_path):
    demo = tmp_path / "d.npz"
    assert dldsctl("demo", "--task", "reach", "--episodes", "3", "--out", str(demo)).returncode == 0
    r = dldsctl("extract", str(demo), "--units", "3", "--loss", "rollout", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    fit = json.loads((tmp_path / "fit.json").read_text())
    assert fit["demos"] == 3 and fit["loss"] == "rollout"
    for unit in fit["units"]:
        assert len(unit["goals"]) == 3
        assert unit["rollout_mse"] > 0 and unit["one_step_mse"] > 0
    assert set(np.load(tmp_path / "fit.npz")) >= {"Q", "Lambda", "R", "left", "lam"}
    auto = dldsctl("extract", str(demo), "--units", "2", "--segment", "auto")
    assert auto.returncode == 2 and "--segment auto fits one demo" in auto.stdout + auto.stderr
