"""The fast env step (`env: fast`) gives stock Metaworld's numbers to the bit."""

import mujoco
import numpy as np
import pytest
from helpers import TINY, dldsctl, metrics_without_clock
from scipy.spatial.transform import Rotation

from dldsctl.env.fast import quat_from_matrix
from dldsctl.env.metaworld import FAST_TASKS, EnvBatch, expert_policy

#: 2,000 env steps per task and policy; each env meets a goal variation again, whose hand
#: reset the fast env restores instead of simulating (``dldsctl.env.fast_reset``).
NUM_ENVS, EPISODES, LENGTH = 4, (0, 1, 2, 0, 1), 100
#: Tasks whose step asks whether the gripper's pads touch the object (``touching_main_object``).
TOUCHING_TASKS = ("push-v3", "soccer-v3")


@pytest.mark.slow
@pytest.mark.parametrize("policy", ["random", "expert"])
@pytest.mark.parametrize("task", FAST_TASKS)
def test_fast_and_stock_steps_are_bit_identical(task, policy):
    """Every output of every env step and reset: observation, reward, flags, the whole info
    dict, and after each reset MuJoCo's integration state (what the next step depends on)."""
    stock = EnvBatch(task, NUM_ENVS, seed=3, env="stock")
    fast = EnvBatch(task, NUM_ENVS, seed=3, env="fast")
    assert type(fast.envs[0]) is not type(stock.envs[0])
    rng = np.random.default_rng(7)
    expert = expert_policy(task)
    successes = touches = 0
    for episode in EPISODES:
        obs = stock.reset(episode)
        np.testing.assert_array_equal(fast.reset(episode), obs)
        for a, b in zip(stock.envs, fast.envs, strict=True):
            np.testing.assert_array_equal(integration_state(b), integration_state(a))
            for name in ("xpos", "xquat", "geom_xpos", "geom_xmat"):  # what a reset's obs reads
                np.testing.assert_array_equal(getattr(b.data, name), getattr(a.data, name))
        for _ in range(LENGTH):
            if policy == "random":
                actions = rng.uniform(-1, 1, (NUM_ENVS, 4))
            else:
                actions = np.clip([expert.get_action(o) for o in obs], -1, 1)
            for i, (a, b) in enumerate(zip(stock.envs, fast.envs, strict=True)):
                *outputs, info = a.step(actions[i])
                *fast_outputs, fast_info = b.step(actions[i])
                np.testing.assert_array_equal(fast_outputs[0], outputs[0])
                assert fast_outputs[1:] == outputs[1:]
                assert fast_info == info
                obs[i] = outputs[0]
                successes += int(info["success"] > 0)
                if task in TOUCHING_TASKS:  # its info's grasp_success asks whether pads touch
                    assert b.touching_main_object == a.touching_main_object
                    touches += int(a.touching_main_object)
    if policy == "expert":
        assert successes > 0  # the comparison covered the states near success too
        assert touches > 0 or task not in TOUCHING_TASKS


@pytest.mark.parametrize("task", ["push-v3", "box-close-v3"])
def test_a_float32_action_steps_as_stock_steps_it(task):
    """NumPy computes a float32 action's mocap update and box-close's grab effort in float32;
    the fast step's float path is for float64 actions, and a float32 one gets stock's
    numbers too."""
    stock = EnvBatch(task, 1, seed=5, env="stock")
    fast = EnvBatch(task, 1, seed=5, env="fast")
    rng = np.random.default_rng(11)
    for episode in (0, 1):
        np.testing.assert_array_equal(fast.reset(episode), stock.reset(episode))
        for _ in range(LENGTH):
            action = rng.uniform(-1.5, 1.5, 4).astype(np.float32)
            *outputs, info = stock.envs[0].step(action)
            *fast_outputs, fast_info = fast.envs[0].step(action)
            np.testing.assert_array_equal(fast_outputs[0], outputs[0])
            assert fast_outputs[1:] == outputs[1:]
            assert fast_info == info


def integration_state(env) -> np.ndarray:
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    state = np.empty(mujoco.mj_stateSize(env.model, spec))
    mujoco.mj_getState(env.model, env.data, state, spec)
    return state


def test_the_quaternion_is_scipys_bit_for_bit():
    matrices = Rotation.random(20_000, rng=0).as_matrix()
    # the branches of Markley's method: rotations by ~π about each axis, and the identity
    matrices[:4] = Rotation.from_rotvec(np.pi * np.vstack([np.eye(3), [[0, 0, 0]]])).as_matrix()
    for m in matrices:
        np.testing.assert_array_equal(quat_from_matrix(m), Rotation.from_matrix(m).as_quat())
    skewed = np.diag([1.0, 1.0, 1.0 + 1e-9])  # not orthogonal: scipy orthogonalises it
    np.testing.assert_array_equal(quat_from_matrix(skewed), Rotation.from_matrix(skewed).as_quat())


@pytest.mark.slow
def test_a_run_on_the_stock_step_gives_the_same_csv(tmp_path):
    for name, extra in (("fast", []), ("stock", ["--set", "env=stock"])):
        res = dldsctl(
            *["run", "--algo", "dlds", "--task", "push-v2", "--steps", "1000"],
            *["--results", str(tmp_path / name), *TINY, *extra],
        )
        assert res.returncode == 0, res.stderr
    fast, stock = (next((tmp_path / n).rglob("metrics.csv")) for n in ("fast", "stock"))
    assert fast.relative_to(tmp_path / "fast") == stock.relative_to(tmp_path / "stock")
    assert len(metrics_without_clock(fast)) == 2
    assert metrics_without_clock(fast) == metrics_without_clock(stock)


@pytest.mark.parametrize("sigmoid", ["long_tail", "gaussian"])
def test_the_reward_helpers_are_metaworlds_bit_for_bit(sigmoid):
    from metaworld.utils import reward_utils

    from dldsctl.env import fast_rewards

    rng = np.random.default_rng(0)
    for x, margin, a, b in rng.uniform(0, 0.5, (30_000, 4)):
        x, margin = np.float64(x), np.float64(margin)  # as Metaworld's rewards pass them
        for bounds in ((0.015, 0.05), (0.0, 0.0)):
            kwargs = dict(bounds=bounds, margin=margin, sigmoid=sigmoid)
            stock = reward_utils.tolerance(x, **kwargs)
            assert fast_rewards.tolerance(x, **kwargs) == stock, (x, kwargs)
        assert fast_rewards.hamacher_product(a, b) == reward_utils.hamacher_product(a, b)


@pytest.mark.slow
def test_bench_measures_every_task_in_turns_and_shows_the_medians():
    res = dldsctl(
        "bench",
        *("--task", "reach-v2", "--task", "push-v2", "--algo", "ppo", "--algo", "dlds"),
        *("--steps", "500", "--repeat", "2", "--set", "batch_size=500", "--set", "num_envs=5"),
    )
    assert res.returncode == 0, res.stderr
    out = res.stdout
    assert "random-action env-steps/s, 5 envs, median of 2" in out
    assert "training (one process, 1 thread), median of 2" in out
    env_rows = [line for line in out.splitlines() if line.startswith("│ ") and "%" not in line]
    train_rows = [line for line in out.splitlines() if "%" in line]
    assert [r.split("│")[1].strip() for r in env_rows] == ["reach-v3", "push-v3"]
    tasks_algos = [tuple(c.strip() for c in r.split("│")[1:4]) for r in train_rows]
    assert tasks_algos == [
        ("reach-v3", "ppo", "fast"),
        ("reach-v3", "dlds", "fast"),
        ("push-v3", "ppo", "fast"),
        ("push-v3", "dlds", "fast"),
    ]
    for row in env_rows:  # stock, fast and physics rates and their ratios (no timing asserted)
        assert all(float(c) > 0 for c in row.split("│")[2:7])
    for row in train_rows:  # the physics is faster than stock, so train / physics is smaller
        cells = [c.strip() for c in row.split("│")]
        stock_ratio, physics_ratio = float(cells[5]), float(cells[7])
        assert 0 < physics_ratio < stock_ratio, row


def test_each_fast_env_owns_a_copy_of_the_stock_model():
    """The fast envs copy one compiled model instead of compiling the file each: the copies
    hold stock's model bytes, and a reset that moves a body in one env moves it in no other."""
    stock = EnvBatch("faucet-open-v3", 1, seed=3, env="stock")
    fast = EnvBatch("faucet-open-v3", 2, seed=3, env="fast")
    first, second = fast.envs
    assert first.model is not second.model
    for name in ("body_pos", "geom_size", "site_pos", "qpos0"):
        np.testing.assert_array_equal(
            getattr(first.model, name), getattr(stock.envs[0].model, name)
        )
    before = second.model.body_pos.copy()
    first.model.body_pos[1:] += 0.5
    np.testing.assert_array_equal(second.model.body_pos, before)
