"""The paper's seven tasks' ``compute_reward`` (Metaworld's "v2" reward), term for term, on the
float helpers of ``dldsctl.env.fast_rewards``: the same doubles as stock Metaworld, for the fast
env step. Each function takes the env, the action and the clipped observation, and returns the
tuple that the task's own ``compute_reward`` returns.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from dldsctl.env.fast_rewards import (
    hamacher_product,
    long_tail,
    pads_y,
    per_episode,
    tolerance,
    vector_norm,
)

_FAUCET_OFFSET = np.array([-0.04, 0.0, 0.03])
_SOCCER_SCALING = np.array([3.0, 1.0, 1.0])
_Z_HEAVY = np.array([1.0, 1.0, 3.0])  # an error vector with its z weighted three times
_LID_HANDLE = np.array([0.0, 0.0, 0.02])
_LAID_DOWN = np.array([0.707, 0, 0, 0.707])  # the ideal quaternion of assembly's and box-close's


def reach(env: Any, action: np.ndarray, obs: np.ndarray) -> tuple:
    target = env._target_pos
    tcp_to_target = vector_norm(env.tcp_center - target)
    margin = vector_norm(env.hand_init_pos - target)
    in_place = long_tail(tcp_to_target, 0, 0.05, margin)
    return (10 * in_place, tcp_to_target, in_place)


def faucet_open(env: Any, action: np.ndarray, obs: np.ndarray) -> tuple:
    obj = obs[4:7] + _FAUCET_OFFSET
    tcp = env.tcp_center
    target = env._target_pos
    radius = env._target_radius
    target_to_obj = vector_norm(obj - target)
    target_to_obj_init, tcp_to_obj_init = per_episode(
        env,
        "faucet inits",
        lambda: (
            vector_norm(env.obj_init_pos - target),
            vector_norm(env.obj_init_pos - env.init_tcp),
        ),
    )
    in_place = long_tail(target_to_obj, 0, radius, abs(target_to_obj_init - radius))
    tcp_to_obj = vector_norm(obj - tcp)
    reached = tolerance(
        tcp_to_obj, bounds=(0, 0.01), margin=abs(tcp_to_obj_init - 0.01), sigmoid="gaussian"
    )
    reward = (2 * reached + 3 * in_place) * 2
    reward = 10 if target_to_obj <= radius else reward
    return (reward, tcp_to_obj, 0, target_to_obj, reached, in_place)


def push(env: Any, action: np.ndarray, obs: np.ndarray) -> tuple:
    obj = obs[4:7]
    tcp_opened = obs[3]
    tcp = env.tcp_center
    tcp_to_obj = vector_norm(obj - tcp)
    target_to_obj = vector_norm(obj - env._target_pos)
    target_to_obj_init = per_episode(
        env, "target to obj init", lambda: vector_norm(env.obj_init_pos - env._target_pos)
    )
    in_place = long_tail(target_to_obj, 0, env.TARGET_RADIUS, target_to_obj_init)
    object_grasped = env._gripper_caging_reward(
        action,
        obj,
        object_reach_radius=0.01,
        obj_radius=0.015,
        pad_success_thresh=0.05,
        xz_thresh=0.005,
        high_density=True,
        tcp=tcp,
    )
    reward = 2 * object_grasped
    if tcp_to_obj < 0.02 and tcp_opened > 0:
        reward += 1.0 + reward + 5.0 * in_place
    if target_to_obj < env.TARGET_RADIUS:
        reward = 10.0
    return (reward, tcp_to_obj, tcp_opened, target_to_obj, object_grasped, in_place)


def soccer(env: Any, action: np.ndarray, obs: np.ndarray) -> tuple:
    obj = obs[4:7]
    tcp_opened = obs[3]
    target = env._target_pos
    tcp = env.tcp_center
    tcp_to_obj = vector_norm(obj - tcp)
    target_to_obj = vector_norm((obj - target) * _SOCCER_SCALING)
    target_to_obj_init = vector_norm((obj - env.obj_init_pos) * _SOCCER_SCALING)
    in_place = long_tail(target_to_obj, 0, env.TARGET_RADIUS, target_to_obj_init)
    goal_line = target[1] - 0.1
    if obj[1] > goal_line and abs(obj[0] - target[0]) > 0.10:
        in_place = float(np.clip(in_place - 2 * ((obj[1] - goal_line) / (1 - goal_line)), 0.0, 1.0))
    object_grasped = soccer_caging(env, action, obj, env.OBJ_RADIUS, tcp)
    reward = (3 * object_grasped) + (6.5 * in_place)
    if target_to_obj < env.TARGET_RADIUS:
        reward = 10.0
    return (reward, tcp_to_obj, tcp_opened, vector_norm(obj - target), object_grasped, in_place)


def soccer_caging(
    env: Any, action: np.ndarray, obj_pos: np.ndarray, obj_radius: float, tcp: np.ndarray
) -> float:
    """``SawyerSoccerEnvV3._gripper_caging_reward``, term for term (``tcp``: the env's
    ``tcp_center``)."""
    pad_margin, grip_margin, xz_margin = 0.05, obj_radius + 0.01, 0.005
    left_pad, right_pad = pads_y(env)
    y = float(obj_pos[1])
    left = left_pad - y
    right = y - right_pad
    right_margin = abs(abs(y - env.init_right_pad[1]) - pad_margin)
    left_margin = abs(abs(y - env.init_left_pad[1]) - pad_margin)

    def tol(x: float, upper: float, margin: float) -> float:
        return long_tail(x, obj_radius, upper, margin)

    y_caging = hamacher_product(
        tol(right, pad_margin, right_margin), tol(left, pad_margin, left_margin)
    )
    y_gripping = hamacher_product(
        tol(right, grip_margin, right_margin), tol(left, grip_margin, left_margin)
    )
    xz = vector_norm(_without_y(tcp, obj_pos))
    xz_init = per_episode(
        env,
        "soccer xz init",
        lambda: vector_norm(_without_y(env.obj_init_pos, env.init_tcp)) - xz_margin,
    )
    xz_caging = long_tail(xz, 0, xz_margin, xz_init)
    caging = hamacher_product(y_caging, xz_caging)
    gripping = y_gripping if caging > 0.95 else 0.0
    return (caging + gripping) / 2


def assembly(env: Any, action: np.ndarray, obs: np.ndarray) -> tuple:
    hand = obs[:3]
    wrench = obs[4:7]
    wrench_center = env.data.site_xpos[env._ids("site", "RoundNut")]  # read, not written
    wrench_threshed = wrench.copy()
    if abs(wrench[0] - hand[0]) < env.WRENCH_HANDLE_LENGTH / 2.0:
        wrench_threshed[0] = hand[0]
    reward_quat = quat_reward(obs, 0.4)
    reward_grab = env._gripper_caging_reward(
        action,
        wrench_threshed,
        object_reach_radius=0.01,
        obj_radius=0.015,
        pad_success_thresh=0.02,
        xz_thresh=0.01,
        medium_density=True,
    )
    reward_in_place, success = _assembly_position(wrench_center, env._target_pos)
    reward = (2.0 * reward_grab + 6.0 * reward_in_place) * reward_quat
    if success:
        reward = 10.0
    return (reward, reward_grab, reward_quat, reward_in_place, success)


def quat_reward(obs: np.ndarray, tolerated: float) -> float:
    """Assembly's and box-close's ``_reward_quat``: 1 for the object's ideal orientation, falling
    linearly to 0 at a quaternion error of ``tolerated``."""
    error = vector_norm(obs[7:11] - _LAID_DOWN)
    return max(1.0 - error / tolerated, 0.0)


def grab_effort(action: np.ndarray) -> float:
    """``SawyerBoxCloseEnvV3._reward_grab_effort``: the gripper command mapped to [0, 1]; on a
    float when the action is float64 (NumPy computes a float32 action's in float32)."""
    action = np.asarray(action)
    if action.dtype != np.float64:
        return float(np.clip(((np.clip(action[3], -1, 1) + 1.0) / 2.0), 0.0, 1.0))
    grip = float(action[3])
    return min(max((min(max(grip, -1.0), 1.0) + 1.0) / 2.0, 0.0), 1.0)


def _assembly_position(wrench_center: np.ndarray, target_pos: np.ndarray) -> tuple[float, bool]:
    """``SawyerNutAssemblyEnvV3._reward_pos``, term for term."""
    pos_error = target_pos - wrench_center
    radius = vector_norm(pos_error[:2])
    success = bool(radius < 0.02 and pos_error[2] > 0.0)
    threshold = 0.02 if success else 0.01
    target_height = 0.0
    if radius > threshold:
        target_height = 0.02 * np.log(radius - threshold) + 0.2
    pos_error[2] = target_height - wrench_center[2]
    lifted = wrench_center[2] > 0.02 or radius < threshold
    in_place = 0.1 * float(lifted) + 0.9 * long_tail(
        vector_norm(pos_error * _Z_HEAVY), 0, 0.02, 0.4
    )
    return in_place, success


def box_close(env: Any, action: np.ndarray, obs: np.ndarray) -> tuple:
    reward_grab = grab_effort(action)
    reward_quat = quat_reward(obs, 0.2)
    ready_to_lift, lifted = _box_close_position(obs, env._target_pos)
    reward = sum((2.0 * hamacher_product(reward_grab, ready_to_lift), 8.0 * lifted))
    success = bool(vector_norm(obs[4:7] - env._target_pos) < 0.08)
    if success:
        reward = 10.0
    reward *= reward_quat
    return (reward, reward_grab, ready_to_lift, lifted, success)


def _box_close_position(obs: np.ndarray, target_pos: np.ndarray) -> tuple[float, float]:
    """``SawyerBoxCloseEnvV3._reward_pos``, term for term."""
    hand = obs[:3]
    lid = obs[4:7] + _LID_HANDLE
    radius = vector_norm(hand[:2] - lid[:2])
    floor = 0.0 if radius <= 0.02 else 0.04 * np.log(radius - 0.02) + 0.4
    above_floor = 1.0 if hand[2] >= floor else long_tail(floor - hand[2], 0.0, 0.01, floor / 2.0)
    in_place = long_tail(vector_norm(hand - lid), 0, 0.02, 0.5)
    ready_to_lift = hamacher_product(above_floor, in_place)
    to_box = vector_norm((target_pos - lid) * _Z_HEAVY)
    lifted = 0.2 * float(lid[2] > 0.04) + 0.8 * long_tail(to_box, 0, 0.05, 0.25)
    return ready_to_lift, lifted


def bin_picking(env: Any, action: np.ndarray, obs: np.ndarray) -> tuple:
    hand = obs[:3]
    obj = obs[4:7]
    target_to_obj = vector_norm(obj - env._target_pos)
    if env._target_to_obj_init is None:
        env._target_to_obj_init = target_to_obj
    in_place = long_tail(target_to_obj, 0, env.TARGET_RADIUS, env._target_to_obj_init)
    object_grasped = env._gripper_caging_reward(
        action,
        obj,
        obj_radius=0.015,
        pad_success_thresh=0.05,
        object_reach_radius=0.01,
        xz_thresh=0.01,
        desired_gripper_effort=0.7,
        high_density=True,
    )
    reward = hamacher_product(object_grasped, in_place)
    near_object = bool(vector_norm(obj - hand) < 0.04)
    pinched_without_obj = bool(obs[3] < 0.43)
    lifted = bool(obj[2] - 0.02 > env.obj_init_pos[2])
    grasp_success = near_object and lifted and not pinched_without_obj
    if grasp_success:
        reward += 1.0 + 5.0 * hamacher_product(_bin_picking_above_floor(env, hand), in_place)
    if target_to_obj < env.TARGET_RADIUS:
        reward = 10.0
    return (reward, near_object, grasp_success, target_to_obj, object_grasped, in_place)


def _bin_picking_above_floor(env: Any, hand: np.ndarray) -> float:
    """Bin-picking's "above floor" term, which its reward reads only once the object is
    grasped: stock computes it at every step, to the same value (it cannot raise)."""
    radii = [
        vector_norm(hand[:2] - env.obj_init_pos[:2]),
        vector_norm(hand[:2] - env._target_pos[:2]),
    ]
    floor = min([0.02 * np.log(r - 0.03) + 0.2 if r > 0.03 else 0.0 for r in radii])
    if hand[2] >= floor:
        return 1.0
    return long_tail(max(floor - hand[2], 0.0), 0.0, 0.01, 0.05)


def _without_y(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(a + [0, -a_y, 0]) - (b + [0, -b_y, 0])``, as the soccer reward drops the y of two
    vectors before their difference: the same doubles (``x + 0.0`` is ``x`` up to the sign of a
    zero, which no square sees; ``a_y - a_y`` is ``a_y + (-a_y)``), in two array operations."""
    gap = a - b
    a_y, b_y = float(a[1]), float(b[1])
    gap[1] = (a_y - a_y) - (b_y - b_y)
    return gap


def push_state(env: Any, obs: np.ndarray, action: np.ndarray) -> tuple[float, dict]:
    """``SawyerPushEnvV3.evaluate_state`` (``caged_object_state``)."""
    return caged_object_state(env, obs, action, env.TARGET_RADIUS)


def soccer_state(env: Any, obs: np.ndarray, action: np.ndarray) -> tuple[float, dict]:
    """``SawyerSoccerEnvV3.evaluate_state`` (``caged_object_state``)."""
    return caged_object_state(env, obs, action, 0.07)


def caged_object_state(
    env: Any, obs: np.ndarray, action: np.ndarray, success_radius: float
) -> tuple[float, dict]:
    """Push's and soccer's ``evaluate_state``: the same reward and info, with the contact scan
    of "grasp_success" last in its ``and`` instead of first. The scan reads and changes nothing,
    and the other two terms are cheap and mostly false (the object is rarely lifted), so the
    value is stock's and the scan runs only when it decides it."""
    if not env._set_task_called:
        raise RuntimeError("You must call env.set_task before using env.evaluate_state")
    obj = obs[4:7]
    reward, tcp_to_obj, tcp_opened, target_to_obj, object_grasped, in_place = env.compute_reward(
        action, obs
    )
    assert env.obj_init_pos is not None
    grasp_success = float(
        (tcp_opened > 0) and (obj[2] - 0.02 > env.obj_init_pos[2]) and env.touching_main_object
    )
    info = {
        "success": float(target_to_obj <= success_radius),
        "near_object": float(tcp_to_obj <= 0.03),
        "grasp_success": grasp_success,
        "grasp_reward": object_grasped,
        "in_place_reward": in_place,
        "obj_to_target": target_to_obj,
        "unscaled_reward": reward,
    }
    return reward, info


TaskReward = Callable[[Any, np.ndarray, np.ndarray], tuple]

#: The fast ``compute_reward`` of each task that has one.
TASK_REWARDS: dict[str, TaskReward] = {
    "reach-v3": reach,
    "faucet-open-v3": faucet_open,
    "push-v3": push,
    "soccer-v3": soccer,
    "assembly-v3": assembly,
    "box-close-v3": box_close,
    "bin-picking-v3": bin_picking,
}

TaskState = Callable[[Any, np.ndarray, np.ndarray], tuple[float, dict]]

#: The fast ``evaluate_state`` of each task that has one (the others keep stock's, which calls
#: the fast ``compute_reward``).
TASK_STATES: dict[str, TaskState] = {"push-v3": push_state, "soccer-v3": soccer_state}
