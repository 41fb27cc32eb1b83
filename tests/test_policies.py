"""The paper's policies: dLDS, O-LDS, NDP, NDP-Residual, and the baselines (§4.3-4.5, §5)."""

import math

import numpy as np
import pytest
import torch

from dldsctl.env.metaworld import ACTION_SCALE, OBS_DIM
from dldsctl.maths import dmp, lds
from dldsctl.maths.dmp import dmp_rollout, dmp_rollout_loop
from dldsctl.storage.config import resolve_config
from dldsctl.training.algos import REGISTRY
from dldsctl.training.policies.base import (
    KStepGaussian,
    entropy,
    log_prob,
    mlp,
    step_log_probs,
)
from dldsctl.training.policies.build import build_policy
from dldsctl.training.policies.dlds import GOAL_SCALE, unit_index
from dldsctl.training.ppo import Batch, LossSettings, SeededUpdate, make_optimizer, ppo_update
from dldsctl.training.settings import PPOSettings, RunSettings
from dldsctl.training.trainer import Trainer


def policy_for(algo: str, **overrides):
    cfg = resolve_config(algo, "reach-v3", 0, 1000, overrides)
    return build_policy(RunSettings.of(cfg)), cfg


def random_inputs(b: int = 16, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(b, OBS_DIM, generator=g)
    hand = torch.rand(b, 3, generator=g) * 0.3 + torch.tensor([0.0, 0.5, 0.1])
    step = torch.randint(0, 100, (b,), generator=g).float()
    return obs, hand, step


def randomise_actor(policy, std: float) -> None:
    """Replace the near-zero initial head by random weights, so the outputs matter."""
    with torch.no_grad():
        for p in policy.actor.parameters():
            p.normal_(0, std)


def fake_batch(policy, b: int = 64) -> Batch:
    obs, hand, step = random_inputs(b)
    with torch.no_grad():
        dist = policy.distribution(obs, hand, step)
        actions = dist.sample()
        logp = log_prob(dist, actions)
    adv = torch.randn(b, 1, generator=torch.Generator().manual_seed(1))
    return Batch(obs, hand, step, actions, logp[:, None], adv, torch.randn(b, 1), obs[:, None])


def test_unit_index_switches_exactly_at_the_segment_boundaries():
    t = torch.arange(100).float()
    j = unit_index(t, 100, 3)
    boundaries = [i for i in range(1, 100) if j[i] != j[i - 1]]
    assert boundaries == [math.ceil(100 * 1 / 3), math.ceil(100 * 2 / 3)]  # 34, 67
    assert j[0] == 0 and j[-1] == 2
    assert unit_index(torch.tensor([100.0]), 100, 3).item() == 2
    j5 = unit_index(torch.arange(100).float(), 100, 5)
    assert [i for i in range(1, 100) if j5[i] != j5[i - 1]] == [20, 40, 60, 80]


def test_the_ppo_loss_reaches_q_and_lambda():
    """The log-likelihood's gradient with respect to every unit's Q and Λ is the true one
    (central differences, in float64): the k-step integration carries the units' effect to
    the actions, and nothing detaches it."""
    policy, cfg = policy_for("dlds")
    randomise_actor(policy, 0.3)
    policy = policy.double()
    obs, hand, step = (x.double() for x in random_inputs())

    def loss() -> torch.Tensor:
        dist = policy.distribution(obs, hand, step)
        return -(log_prob(dist, target)).mean()

    with torch.no_grad():
        target = policy.distribution(obs, hand, step).mean + 0.3
    loss().backward()
    for name, p in policy.eigen.items():
        assert p.grad is not None and p.grad.abs().sum() > 0, name
        flat, grad = p.data.view(-1), p.grad.view(-1)
        for i in torch.linspace(0, flat.numel() - 1, 4).long().tolist():
            with torch.no_grad():
                flat[i] += 1e-6
                up = float(loss())
                flat[i] -= 2e-6
                down = float(loss())
                flat[i] += 1e-6
            numeric = (up - down) / 2e-6
            assert grad[i].item() == pytest.approx(numeric, rel=1e-4, abs=1e-7), (name, i)


def test_eigenvalues_stay_in_range_after_training_steps():
    policy, cfg = policy_for("dlds")
    opt = make_optimizer(policy, 3e-4, 1.0)  # an absurd LDS learning rate
    batch = fake_batch(policy)
    before = policy.lds_matrices().detach().clone()
    ppo = PPOSettings.of({**cfg, "epochs": 3, "minibatches": 4})
    loss = LossSettings.of(ppo, per_step=False)
    ppo_update(policy, opt, batch, ppo, loss, torch.Generator().manual_seed(0))
    r = policy.lds_matrices().detach()
    assert not torch.allclose(r, before)
    eig = torch.linalg.eigvals(r)
    assert (eig.real < 0).all() and (eig.real > -1).all()


def kl_stopped_update(target: float, hold_actor: bool = False) -> tuple:
    """A fresh seeded dLDS policy after one PPO update (3 epochs of 4 minibatches) with KL
    target ``target``; ``hold_actor``: the stop holds the actor and the critic goes on.
    Returns the policy, its optimiser and its actor's parameters."""
    _, cfg = policy_for("dlds")
    ppo = PPOSettings.of({**cfg, "epochs": 3, "minibatches": 4})
    torch.manual_seed(0)
    policy, _ = policy_for("dlds")
    opt = make_optimizer(policy, 3e-4, 1e-3)
    critic = {id(p) for p in policy.critic.parameters()}
    actor = [p for p in policy.parameters() if id(p) not in critic]
    ppo_update(
        policy,
        opt,
        fake_batch(policy),
        ppo,
        LossSettings.of(ppo, per_step=False),
        torch.Generator().manual_seed(0),
        seeded=SeededUpdate(target_kl=target, hold_on_stop=actor if hold_actor else None),
    )
    return policy, opt, actor


def test_a_kl_target_stops_the_update_at_the_first_minibatch_past_it():
    steps = {target: kl_stopped_update(target)[1].steps for target in (0.0, 1e-12)}
    # no target: every minibatch of every epoch; a tiny one: the first minibatch (KL 0 before
    # any step) and the second, whose KL after one step is past it
    assert steps == {0.0: 3 * 4, 1e-12: 2}


def test_a_kl_stop_that_holds_the_actor_lets_the_critic_learn_on():
    stopped, stopped_opt, stopped_actor = kl_stopped_update(1e-12)
    held, held_opt, held_actor = kl_stopped_update(1e-12, hold_actor=True)
    assert (stopped_opt.steps, held_opt.steps) == (2, 3 * 4)  # the critic steps on
    for a, b in zip(stopped_actor, held_actor, strict=True):
        assert torch.equal(a, b)  # the actor where the stop left it
    for a, b in zip(stopped.critic.parameters(), held.critic.parameters(), strict=True):
        assert not torch.equal(a, b)


def test_the_lds_learning_rate_is_a_separate_group():
    policy, cfg = policy_for("dlds")
    opt = make_optimizer(policy, cfg["learning_rate"], cfg["lds_learning_rate"])
    lrs = {g.get("name", "net"): g["lr"] for g in opt.param_groups}
    assert lrs == {"net": 3e-4, "lds": 1e-3}
    assert sum(p.numel() for p in opt.param_groups[1]["params"]) == 3 * (9 + 3 + 9 + 3)


@pytest.mark.parametrize("algo", ["dlds", "dlds-nores", "olds"])
def test_the_gaussian_mean_is_the_integrated_lds_rollout(algo):
    policy, cfg = policy_for(algo)
    randomise_actor(policy, 0.3)
    obs, hand, step = random_inputs()
    mean = policy.mean_actions(obs, hand, step)
    assert mean.shape == (16, 5, 4)
    out = policy.actor(obs)
    j = unit_index(step, 100, 3)
    rows = torch.arange(16)
    goal = hand + GOAL_SCALE * out[:, :9].view(16, 3, 3)[rows, j]
    if algo == "olds":  # R_j from this decision's (Q, Λ), Eq. 9-10, built here independently
        lds_out = out[:, 9 + 15 + 5 :].view(16, 3, 24)[rows, j].double()  # after goals, …, grab
        q, _ = lds.eigenvector_matrix(
            lds_out[:, :9].view(16, 3, 3), lds_out[:, 18:21], lds_out[:, 9:18].view(16, 3, 3)
        )
        lam = lds.stable_eigenvalues(lds_out[:, 21:24] * 10.0 + policy.lam0)
        r = (q @ torch.diag_embed(lam) @ torch.linalg.inv(q)).float()
    else:
        r = policy.lds_matrices()[j]
    res = out[:, 9:24].view(16, 5, 3) * ACTION_SCALE if algo != "dlds-nores" else None
    vel, pos = lds.euler_rollout(r, hand, goal, 5, 1.0, res)
    # float32 policy against a double R for O-LDS, whose Q may be ill-conditioned (cond ≤ e⁶)
    tol = 1e-3 if algo == "olds" else 1e-5
    torch.testing.assert_close(mean[..., :3], vel / ACTION_SCALE, atol=tol, rtol=tol)
    torch.testing.assert_close(
        mean[..., :3] * ACTION_SCALE, pos[:, 1:] - pos[:, :-1], atol=tol * ACTION_SCALE, rtol=tol
    )


@pytest.mark.parametrize("algo", ["ndp", "ndp-res"])
def test_the_ndp_mean_is_the_integrated_dmp(algo):
    policy, cfg = policy_for(algo)
    randomise_actor(policy, 0.1)
    obs, hand, step = random_inputs()
    mean = policy.mean_actions(obs, hand, step)
    out = policy.actor(obs)
    goal = hand + GOAL_SCALE * out[:, :3]
    w = 100.0 * out[:, 3:21].view(16, 3, 6)
    pos = dmp_rollout_loop(hand.double(), goal.double(), w.double(), 5).float()
    xyz = (pos[:, 1:] - pos[:, :-1]) / ACTION_SCALE
    if algo == "ndp-res":
        xyz = xyz + out[:, 26:41].view(16, 5, 3)
    torch.testing.assert_close(mean[..., :3], xyz, atol=1e-3, rtol=1e-4)
    assert not torch.allclose(mean[:, 0, :3], mean[:, 1, :3])  # not one action held k steps


def test_closed_form_dmp_equals_the_sub_step_integration():
    g = torch.Generator().manual_seed(0)
    y0, goal = (
        torch.randn(5, 3, generator=g, dtype=torch.float64),
        torch.randn(5, 3, generator=g, dtype=torch.float64),
    )
    w = 50 * torch.randn(5, 3, 6, generator=g, dtype=torch.float64)
    for steps in (1, 5, 7):
        torch.testing.assert_close(
            dmp_rollout(y0, goal, w, steps), dmp_rollout_loop(y0, goal, w, steps)
        )
    # with zero forcing the DMP converges towards the goal
    far = dmp_rollout_loop(y0, goal, torch.zeros_like(w), 40)
    assert (far[:, -1] - goal).abs().max() < (y0 - goal).abs().max()


@pytest.mark.slow
@pytest.mark.parametrize("algo", sorted(REGISTRY))
def test_every_algorithm_trains_two_iterations_on_a_real_task(algo):
    """Two real iterations update every trainable part of every algorithm's policy (actor,
    critic, the global units where there are any) with the Adam steps the schedule plans, and
    report finite losses."""
    cfg = resolve_config(
        algo, "reach-v3", 0, 1000, {"batch_size": 500, "num_envs": 5, "eval_every": 0}
    )
    trainer = Trainer(RunSettings.of(cfg))
    before = {name: p.detach().clone() for name, p in trainer.policy.named_parameters()}
    rows = [trainer.iteration() for _ in range(2)]
    trainer.close()
    for row in rows:
        for key in ("policy_loss", "value_loss", "approx_kl", "average_return"):
            assert np.isfinite(row[key]), (key, row)
        assert 0 <= row["clip_fraction"] <= 1 and row["approx_kl"] != 0
    assert rows[1]["env_steps"] == 1000
    decisions = 500 // trainer.policy.rollout
    count, _ = trainer.settings.minibatch_shape(decisions, 500)
    assert [r["optimizer_steps"] for r in rows] == [cfg["epochs"] * count * i for i in (1, 2)]
    moved = {
        name for name, p in trainer.policy.named_parameters() if not torch.equal(p, before[name])
    }
    assert any(name.startswith("critic") for name in moved), moved
    assert any(not name.startswith("critic") for name in moved), moved
    units = {id(p) for p in trainer.policy.lds_parameters()}
    for name, p in trainer.policy.named_parameters():
        if id(p) in units:
            assert name in moved, f"{algo}: the global unit parameter {name} did not learn"


def one_factor_gaussian(mean, log_std, shared_log_std):
    """Per action number: covariance diag(s²) + c²·11ᵀ over the k steps (torch's reference)."""
    return [
        torch.distributions.MultivariateNormal(
            mean[..., d],
            torch.diag(torch.exp(2 * log_std[:, d])) + torch.exp(2 * shared_log_std[d]),
        )
        for d in range(mean.shape[-1])
    ]


def test_coherent_step_log_probs_add_up_to_the_one_factor_gaussian_density():
    g = torch.Generator().manual_seed(3)
    mean = torch.randn(8, 5, 4, generator=g)
    log_std = 0.4 * torch.randn(5, 4, generator=g)
    shared = 0.4 * torch.randn(4, generator=g)
    dist = KStepGaussian(mean, log_std, shared)
    actions = dist.sample()
    reference = one_factor_gaussian(mean, log_std, shared)
    expected = sum(m.log_prob(actions[..., d]) for d, m in enumerate(reference))
    torch.testing.assert_close(log_prob(dist, actions), expected, rtol=1e-5, atol=1e-4)
    # the first step's term is its marginal: N(mean, s² + c²)
    var0 = torch.exp(2 * log_std[0]) + torch.exp(2 * shared)
    first = torch.distributions.Normal(mean[:, 0], var0.sqrt()).log_prob(actions[:, 0]).sum(-1)
    torch.testing.assert_close(step_log_probs(dist, actions)[:, 0], first, rtol=1e-5, atol=1e-4)
    ent = sum(m.entropy() for m in reference)[0]
    torch.testing.assert_close(entropy(dist), ent, rtol=1e-5, atol=1e-4)


def test_coherent_noise_is_shared_by_the_steps_of_one_decision_only():
    policy, _ = policy_for("ppo-multi")
    assert policy.shared_log_std is not None
    obs, hand, step = random_inputs(1)
    torch.manual_seed(0)
    with torch.no_grad():
        dist = policy.distribution(
            obs.expand(20_000, -1), hand.expand(20_000, -1), step.repeat(20_000)
        )
        noise = (dist.sample() - dist.mean).numpy()
    # at init s = c = 1: half of each action number's variance is shared by the 5 steps
    corr_steps = np.corrcoef(noise[:, 0, 0], noise[:, 4, 0])[0, 1]
    corr_numbers = np.corrcoef(noise[:, 0, 0], noise[:, 0, 1])[0, 1]
    assert abs(corr_steps - 0.5) < 0.03 and abs(corr_numbers) < 0.03
    assert abs(noise[:, :, 2].var() - 1.0) < 0.05


@pytest.mark.parametrize("algo", ["ppo-multi", "dlds", "olds", "ndp-res"])
def test_k_step_algorithms_explore_coherently_unless_told_otherwise(algo):
    coherent, cfg = policy_for(algo)
    assert cfg["exploration"] == "coherent" and coherent.shared_log_std is not None
    assert policy_for(algo, exploration="independent")[0].shared_log_std is None
    assert policy_for(algo, rollout=1)[0].shared_log_std is None  # nothing to share at k = 1
    assert "exploration" not in resolve_config("ppo", "reach-v3", 0, 1000, {})


def test_ndp_constants_are_those_of_the_ndp_release():
    """a_x = 1, b_z = a_z / 4, 6 bases with centres exp(−a_x · linspace(0, 1, 6)) and widths
    6^1.5 / c / a_x (Bahl et al. 2020, dmp_layer.DMPParameters), 8 sub-steps per env step;
    a_z = 10 here (the release's class default is 25, see docs/method.md)."""
    assert (dmp.A_X, dmp.A_Z, dmp.BASES, dmp.SUBSTEPS) == (1.0, 10.0, 6, 8)
    c, h = dmp.basis_centres()
    centres = [1.0, 0.818731, 0.670320, 0.548812, 0.449329, 0.367879]
    widths = [14.6969, 17.9509, 21.9255, 26.7799, 32.7088, 39.9507]
    torch.testing.assert_close(c, torch.tensor(centres), atol=1e-5, rtol=0)
    torch.testing.assert_close(h, torch.tensor(widths), atol=1e-3, rtol=0)
    # b_z = a_z / 4: critically damped, y(t) = 1 − (1 + a_z t / 2) exp(−a_z t / 2) towards a
    # goal of 1 without forcing; one decision is one unit of DMP time (τ = 1)
    y0, goal = torch.zeros(1, 1, dtype=torch.float64), torch.ones(1, 1, dtype=torch.float64)
    weights = torch.zeros(1, 1, 6, dtype=torch.float64)
    pos = dmp.dmp_rollout_loop(y0, goal, weights, 100)[0, :, 0]
    assert bool((pos[1:] >= pos[:-1]).all()) and float(pos.max()) <= 1.0  # no overshoot
    assert abs(float(pos[-1]) - (1 - 6 * np.exp(-5.0))) < 2e-3


def test_the_mlp_computes_what_its_layers_compute_to_the_bit():
    """The MLPs skip the module call per layer; their outputs and gradients are nn.Sequential's
    (committed runs re-run to the same metrics only if they are)."""
    torch.manual_seed(0)
    net = mlp([OBS_DIM, 64, 64, 7], out_scale=0.01)
    assert [name for name, _ in net.named_parameters()][:2] == ["0.weight", "0.bias"]
    x = torch.randn(31, OBS_DIM)
    fast = net(x)
    (fast**2).sum().backward()
    grads = [p.grad.clone() for p in net.parameters()]
    net.zero_grad()
    plain = torch.nn.Sequential.forward(net, x)
    (plain**2).sum().backward()
    assert torch.equal(fast, plain)
    assert all(torch.equal(g, p.grad) for g, p in zip(grads, net.parameters(), strict=True))


def test_every_policy_option_has_one_declaration():
    """An algorithm's option defaults, their types and their meanings come from the option's
    declaration, and an algorithm that does not take an option builds with its ``off``
    value: no second default lives anywhere else."""
    from dldsctl.storage.config import KEY_MEANINGS, key_table
    from dldsctl.training.algos import K_STEP_OPTIONS, LDS_OPTIONS, OPTION_KEYS
    from dldsctl.training.policies.build import policy_settings

    for name, value in {**K_STEP_OPTIONS, **LDS_OPTIONS}.items():
        assert value == OPTION_KEYS[name].default
    for algorithm in REGISTRY.values():
        for name, value in algorithm.options.items():
            assert type(value) is OPTION_KEYS[name].kind, (algorithm.name, name)
            assert not OPTION_KEYS[name].problem(value), (algorithm.name, name)
        assert not algorithm.meanings  # the built-ins' meanings are the declarations'
    table = {row[0]: row[3] for row in key_table()}
    for name, declaration in OPTION_KEYS.items():
        assert table[name] == KEY_MEANINGS[name] == declaration.meaning
    ppo = policy_settings(RunSettings.of(resolve_config("ppo", "reach-v3", 0, 1000, {})))
    assert ppo.shape.rollout == OPTION_KEYS["rollout"].off == 1
    assert ppo.units is ppo.residual is ppo.dt is None
    dlds = policy_settings(
        RunSettings.of(resolve_config("dlds", "reach-v3", 0, 1000, {"rollout": 2}))
    )
    assert (dlds.shape.rollout, dlds.units, dlds.residual) == (2, 3, True)


@pytest.mark.parametrize("algo", ["ppo", "dlds"])
def test_a_round_held_fixed_decides_as_every_decision_computing_its_own_terms(algo):
    """While collecting, the terms of the parameters alone (R_j, the noise scales, the
    log-probabilities' normaliser) are computed once a round: the decisions, their noise and
    their log-probabilities are those computed afresh, to the bit, and a parameter changed
    after the round is seen by the next one."""
    policy, _ = policy_for(algo)
    randomise_actor(policy, 0.3)

    def decide(seed: int, step: float):
        obs, hand, _ = random_inputs(8, seed)
        dist = policy.distribution(obs, hand, torch.full((8,), step))
        actions = dist.sample(torch.Generator().manual_seed(seed))
        return actions, step_log_probs(dist, actions), policy.value(obs)

    with torch.inference_mode():
        afresh = [decide(s, 10.0 * s) for s in range(1, 6)]
        with policy.held_fixed():
            held = [decide(s, 10.0 * s) for s in range(1, 6)]
    for one, other in zip(afresh, held, strict=True):
        for a, b in zip(one, other, strict=True):
            assert torch.equal(a, b)
    with torch.no_grad():
        policy.log_std.add_(0.5)
        if algo == "dlds":
            policy.eigen["lam"].add_(0.5)
    with torch.inference_mode(), policy.held_fixed():
        changed = decide(1, 10.0)
    assert not torch.equal(changed[0], afresh[0][0])
    assert not torch.equal(changed[1], afresh[0][1])
