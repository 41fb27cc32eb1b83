"""The fast env step (config key ``env: fast``): stock Metaworld's numbers without its overhead.

A stock Metaworld step spends more time in Python than in MuJoCo: it looks MuJoCo objects up by
name on every call, turns each object's rotation matrix into a quaternion through scipy
(``Rotation.from_matrix``, ~150 µs a call), decides whether the gripper touches an object by
iterating over MuJoCo's contact structs, and builds its rewards from ``np.where`` on 0-d
arrays. ``fast_class`` derives from a task's Metaworld class and replaces exactly those pieces,
each with code that computes the same floats by the same operations in the same order:

- names resolve to ids once, and positions are read from ``data.xpos``/``data.site_xpos`` rows;
- the quaternion is scipy's own algorithm (Markley's, the same branch choice and normalisation)
  on plain floats; a matrix that is not orthogonal to 1e-13 goes to scipy itself;
- the contact forces are read from the contact arrays as lists and summed in contact order;
- the rewards are each task's own terms on floats (``fast_tasks``, ``fast_rewards``).

The physics (``mj_step``, ``mj_forward``) stays MuJoCo's. That the fast env equals the stock
env to the bit is a test (``tests/test_fast_env.py``), for the paper's seven tasks under random
actions and the scripted expert.
"""

from __future__ import annotations

import copy
import functools
import math
from typing import Any

import mujoco
import numpy as np
from metaworld.sawyer_xyz_env import SawyerXYZEnv

from dldsctl.env.fast_reset import CANONICAL, ERASED, HandReset, HandResets
from dldsctl.env.fast_rewards import gripper_caging_reward, per_episode, vector_norm
from dldsctl.env.fast_tasks import TASK_REWARDS, TASK_STATES

#: Where each of the paper's tasks reads its object for the observation: the position's
#: (``"body"`` or ``"site"``, name), and the orientation's: ``"xquat"`` (a body's quaternion,
#: read as it is) or ``"geom_xmat"``/``"xmat"`` (a rotation matrix that stock turns into a
#: quaternion through scipy).
OBJECT_SOURCES: dict[str, tuple[tuple[str, str], tuple[str, str]]] = {
    "faucet-open-v3": (("site", "handleStartOpen"), ("xquat", "faucetBase")),
    "reach-v3": (("body", "obj"), ("geom_xmat", "objGeom")),
    "soccer-v3": (("body", "soccer_ball"), ("xmat", "soccer_ball")),
    "assembly-v3": (("site", "RoundNut-8"), ("xquat", "RoundNut")),
    "push-v3": (("body", "obj"), ("geom_xmat", "objGeom")),
    "box-close-v3": (("body", "top_link"), ("xquat", "top_link")),
    "bin-picking-v3": (("body", "obj"), ("xquat", "obj")),
}
#: What faucet-open's ``_get_pos_objects`` adds to the handle's site.
_FAUCET_HANDLE = np.array([0.0, 0.0, -0.01])
#: The id kind of each orientation source.
_ORIENTATION_KIND = {"xquat": "body", "geom_xmat": "geom", "xmat": "body"}
#: The observation's length: hand (3), gripper (1), object padding (14), the previous of those
#: (18), the goal (3).
_OBS_LEN = 39
#: ``np.clip``'s ufunc, called directly (``np.clip`` reaches it through three Python layers).
try:
    _CLIP = np._core.umath.clip  # NumPy 2
except AttributeError:  # NumPy 1
    _CLIP = np.core.umath.clip

#: The hand's fixed orientation, set with every action (as ``SawyerXYZEnv.set_xyz_action`` does).
_MOCAP_QUAT = np.array([1.0, 0.0, 1.0, 0.0])
#: The info of a step after MuJoCo went unstable (``SawyerXYZEnv.step``'s).
_UNSTABLE_INFO = {
    "success": False,
    "near_object": 0.0,
    "grasp_success": False,
    "grasp_reward": 0.0,
    "in_place_reward": 0.0,
    "obj_to_target": 0.0,
    "unscaled_reward": 0.0,
}
#: A rotation matrix whose Gram matrix is this close to I needs no orthogonalisation in scipy.
_ORTHOGONAL = 1e-13


def quat_from_matrix(m: np.ndarray) -> np.ndarray:
    """``Rotation.from_matrix(m).as_quat()`` (x, y, z, w) for a 3×3 rotation matrix, bit for bit.

    Markley's method as scipy implements it: the largest of the diagonal and the trace picks
    the branch (the first on ties), then the quaternion is divided by its norm.
    """
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = m.ravel().tolist()
    if not _is_orthogonal(m00, m01, m02, m10, m11, m12, m20, m21, m22):
        from scipy.spatial.transform import Rotation

        return Rotation.from_matrix(m.reshape(3, 3)).as_quat()
    trace = m00 + m11 + m22
    best, choice = m00, 0
    if m11 > best:
        best, choice = m11, 1
    if m22 > best:
        best, choice = m22, 2
    if trace > best:
        choice = 3
    if choice == 0:
        q = (1 - trace + 2 * m00, m10 + m01, m20 + m02, m21 - m12)
    elif choice == 1:
        q = (m10 + m01, 1 - trace + 2 * m11, m21 + m12, m02 - m20)
    elif choice == 2:
        q = (m20 + m02, m21 + m12, 1 - trace + 2 * m22, m10 - m01)
    else:
        q = (m21 - m12, m02 - m20, m10 - m01, 1 + trace)
    norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return np.array([q[0] / norm, q[1] / norm, q[2] / norm, q[3] / norm])


def _is_orthogonal(
    m00: float,
    m01: float,
    m02: float,
    m10: float,
    m11: float,
    m12: float,
    m20: float,
    m21: float,
    m22: float,
) -> bool:
    """Whether the row-major 3×3 ``m`` has M Mᵀ within ``_ORTHOGONAL`` of I (False on NaN)."""
    tol = _ORTHOGONAL
    return (
        abs(m00 * m00 + m01 * m01 + m02 * m02 - 1.0) <= tol
        and abs(m00 * m10 + m01 * m11 + m02 * m12) <= tol
        and abs(m00 * m20 + m01 * m21 + m02 * m22) <= tol
        and abs(m10 * m10 + m11 * m11 + m12 * m12 - 1.0) <= tol
        and abs(m10 * m20 + m11 * m21 + m12 * m22) <= tol
        and abs(m20 * m20 + m21 * m21 + m22 * m22 - 1.0) <= tol
    )


def _main_object_id(env: object) -> int:
    """``SawyerXYZEnv._get_id_main_object``: the id of the geom "objGeom"."""
    return env._ids("geom", "objGeom")  # type: ignore[attr-defined]


@functools.cache
def compiled_model(path: str) -> mujoco.MjModel:
    """The model of a MuJoCo XML file, compiled once per process (never handed out: each env
    gets a copy of it, which Metaworld's resets then change)."""
    return mujoco.MjModel.from_xml_path(path)


class FastStep:
    """The fast step, mixed in before a Metaworld env class by ``fast_class``: every method
    computes stock's numbers (docs/performance.md says how). The class ``fast_class`` makes
    gives the per-task attributes: ``_fast_task``, ``_fast_task_reward`` (a hand-written
    ``compute_reward`` or None), ``_fast_position`` and ``_fast_orientation`` (where the
    object's pose is read), and its own ``_hand_resets`` and ``_fast_ids`` caches."""

    _fast_task: str
    _fast_task_reward: Any
    _fast_position: tuple[str, str]
    _fast_orientation: tuple[str, str]
    _hand_resets: HandResets
    _fast_ids: dict[tuple[str, str], int]
    _hand_reset_call: str | None = None

    def __init__(self, *args: object, **kwargs: object) -> None:
        self._fast_episode: dict = {}  # fast_rewards.per_episode's store, emptied by reset
        super().__init__(*args, **kwargs)

    def _initialize_simulation(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        """``MujocoEnv._initialize_simulation`` on a copy of the model compiled once per
        file: the same bytes, for a copy (~1 ms) instead of a compile (~0.5 s an env)."""
        model = copy.copy(compiled_model(self.fullpath))
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
        return model, mujoco.MjData(model)

    def reset(
        self, seed: int | None = None, options: dict | None = None
    ) -> tuple[np.ndarray, dict]:
        """``SawyerXYZEnv.reset``, statement for statement; its two hand resets go through
        ``_reset_hand`` below (``dldsctl.env.fast_reset``)."""
        self.curr_path_length = 0
        self._fast_episode = {}
        self._hand_reset_call = ERASED
        try:
            self.reset_model()
            self._hand_reset_call = CANONICAL  # MujocoEnv.reset: mj_resetData, reset_model
            obs, info = super(SawyerXYZEnv, self).reset()
        finally:
            self._hand_reset_call = None
        self._prev_obs = obs[:18].copy()
        obs[18:36] = self._prev_obs
        obs = obs.astype(np.float64)
        return obs, info

    def _reset_hand(self, steps: int = 50) -> None:
        """Stock's hand reset, simulated once per model state (``fast_reset``)."""
        if self._hand_reset_call == ERASED:
            # no physics: mj_resetData erases it; the kinematics are what the rest of
            # reset_model may read (the positions of bodies fixed to the world)
            mujoco.mj_kinematics(self.model, self.data)
            self.init_tcp = self.tcp_center
            return
        if self._hand_reset_call != CANONICAL:
            super()._reset_hand(steps)
            return
        key = HandResets.key(self.model, self.hand_init_pos, steps)
        known = self._hand_resets.get(key)
        if known is None:
            super()._reset_hand(steps)
            self._hand_resets.put(key, HandReset.of(self.model, self.data))
            return
        known.restore(self.model, self.data)
        self.init_tcp = self.tcp_center

    def _ids(self, kind: str, name: str) -> int:
        """The MuJoCo id of a body, site or geom, looked up once per env class (every env
        of the class loads the same model file, so the ids are the same)."""
        try:
            return self._fast_ids[kind, name]
        except KeyError:
            found = self._fast_ids[kind, name] = getattr(self.model, kind)(name).id
            return found

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        """``SawyerXYZEnv.step``, statement for statement, on ids instead of names, less two
        things nothing reads: its re-positioning of the target sites before ``mj_forward``,
        which recomputes every site's position from the model (the sites are set only where
        stock returns without ``mj_forward``), and ``mj_rnePostConstraint``'s body
        accelerations and forces."""
        assert len(action) == 4, f"Actions should be size 4, got {len(action)}"
        self.set_xyz_action(action[:3])
        if self.curr_path_length >= self.max_path_length:
            raise ValueError("You must reset the env manually once truncate==True")
        data = self.data
        grip = action[-1]
        ctrl = data.ctrl
        ctrl[0], ctrl[1] = grip, -grip  # stock's data.ctrl[:] = [grip, -grip] (two actuators)
        mujoco.mj_step(self.model, data, nstep=self.frame_skip)
        # stock's mj_rnePostConstraint is left out: it writes only cacc, cfrc_int and cfrc_ext,
        # which nothing reads (no sensors in these models, no Metaworld term, not mj_forward)
        self.curr_path_length += 1
        if self._did_see_sim_exception:  # as stock: the last stable observation, no reward
            for name, pos in self._target_site_config:
                data.site_xpos[self._ids("site", name)] = pos[:3]
            return self._last_stable_obs, 0.0, False, False, dict(_UNSTABLE_INFO)
        mujoco.mj_forward(self.model, data)
        space = self.sawyer_observation_space
        obs = _CLIP(self._get_obs(), space.low, space.high)
        self._last_stable_obs = obs
        reward, info = self.evaluate_state(obs, action)
        truncate = self.curr_path_length == self.max_path_length
        return np.array(obs, dtype=np.float64), reward, False, truncate, info

    def set_xyz_action(self, action: np.ndarray) -> None:
        """Stock's mocap update: every mocap moves by the clipped action, the hand's (the
        first) is clipped to its box. On floats for a float64 action and one mocap (the
        same operations as stock's arrays), else on arrays, in place."""
        data = self.data
        action = np.asarray(action)
        mocap = data.mocap_pos
        if action.dtype != np.float64 or action.shape != (3,) or len(mocap) != 1:
            pos_delta = _CLIP(action, -1, 1) * self.action_scale
            np.add(mocap, pos_delta, out=mocap)
            hand = mocap[0]
            _CLIP(hand, self.mocap_low, self.mocap_high, out=hand)
            data.mocap_quat = _MOCAP_QUAT
            return
        scale = self.action_scale
        (x, y, z) = mocap[0].tolist()
        (dx, dy, dz) = action.tolist()
        (low_x, low_y, low_z), (high_x, high_y, high_z) = per_episode(
            self, "mocap box", lambda: (self.mocap_low.tolist(), self.mocap_high.tolist())
        )
        # np.clip: max then min, NaN kept (max/min return their first argument then)
        x = min(max(x + min(max(dx, -1.0), 1.0) * scale, low_x), high_x)
        y = min(max(y + min(max(dy, -1.0), 1.0) * scale, low_y), high_y)
        z = min(max(z + min(max(dz, -1.0), 1.0) * scale, low_z), high_z)
        mocap[0, 0], mocap[0, 1], mocap[0, 2] = x, y, z
        if self.curr_path_length == 0:
            # only this method sets the mocap's orientation, to the same value every time
            data.mocap_quat = _MOCAP_QUAT

    def get_body_com(self, body_name: str) -> np.ndarray:
        return self.data.xpos[self._ids("body", body_name)]

    def _get_site_pos(self, site_name: str) -> np.ndarray:
        return self.data.site_xpos[self._ids("site", site_name)].copy()

    def get_endeff_pos(self) -> np.ndarray:
        return self.data.xpos[self._ids("body", "hand")]

    @property
    def tcp_center(self) -> np.ndarray:
        xpos = self.data.site_xpos
        right = xpos[self._ids("site", "rightEndEffector")]
        left = xpos[self._ids("site", "leftEndEffector")]
        return (right + left) / 2.0

    def touching_object(self, object_geom_id: int) -> bool:
        data = self.data
        contact = data.contact
        left_id, right_id = (
            self._ids("geom", "leftpad_geom"),
            self._ids("geom", "rightpad_geom"),
        )
        addresses = forces = None  # read only when a pad touches the object
        left = right = 0  # summed in contact order from 0, as stock's sum() does
        for index, pair in enumerate(contact.geom.tolist()):
            on_left, on_right = left_id in pair, right_id in pair
            if object_geom_id not in pair or not (on_left or on_right):
                continue
            if forces is None:
                addresses, forces = contact.efc_address.tolist(), data.efc_force
            force = forces[addresses[index]]
            if on_left:
                left = left + force
            if on_right:
                right = right + force
        return left > 0 and right > 0

    def compute_reward(self, action: np.ndarray, obs: np.ndarray) -> tuple:
        task_reward = self._fast_task_reward
        if task_reward is None or self.reward_function_version != "v2":
            return super().compute_reward(action, obs)  # type: ignore[misc]
        assert self._target_pos is not None, "`reset_model()` must come first"
        return task_reward(self, action, obs)

    def _get_quat_objects(self) -> np.ndarray:
        kind, name = self._fast_orientation
        if kind == "xquat":
            return self.data.xquat[self._ids("body", name)]
        mats = self.data.geom_xmat if kind == "geom_xmat" else self.data.xmat
        return quat_from_matrix(mats[self._ids(_ORIENTATION_KIND[kind], name)])

    def _get_pos_objects(self) -> np.ndarray:
        kind, name = self._fast_position
        if kind == "body":
            return self.data.xpos[self._ids("body", name)]
        position = self.data.site_xpos[self._ids("site", name)]
        return position + _FAUCET_HANDLE if self._fast_task == "faucet-open-v3" else position

    def _get_obs(self) -> np.ndarray:
        """Stock's observation (hand, gripper, object, the previous of those, goal), each
        part written where ``np.hstack`` puts it."""
        out = np.empty(_OBS_LEN)
        self._observe_current(out)
        out[18:36] = self._prev_obs
        if self._partially_observable:
            out[36:39] = 0.0
        else:
            out[36:39] = self._get_pos_goal()
        self._prev_obs = out[:18].copy()
        return out

    def _get_curr_obs_combined_no_goal(self) -> np.ndarray:
        out = np.empty(18)
        self._observe_current(out)
        return out

    def _observe_current(self, out: np.ndarray) -> None:
        """Write stock's ``_get_curr_obs_combined_no_goal`` into ``out[:18]``."""
        xpos = self.data.xpos
        out[0:3] = xpos[self._ids("body", "hand")]
        gap = xpos[self._ids("body", "rightclaw")] - xpos[self._ids("body", "leftclaw")]
        out[3] = min(max(vector_norm(gap) / 0.1, 0.0), 1.0)
        obj_pos = self._get_pos_objects()
        obj_quat = self._get_quat_objects()
        if len(obj_pos) == 3:
            out[4:7] = obj_pos
            out[7:11] = obj_quat
            out[11:18] = 0.0
            return
        out[4:18] = 0.0
        for i in range(len(obj_pos) // 3):
            out[4 + 7 * i : 7 + 7 * i] = obj_pos[3 * i : 3 * i + 3]
            out[7 + 7 * i : 11 + 7 * i] = obj_quat[4 * i : 4 * i + 4]


@functools.cache
def fast_class(cls: type, task: str) -> type:
    """A subclass of ``task``'s Metaworld env class ``cls`` whose step computes the same numbers
    faster: ``FastStep`` before ``cls``, with the task's attributes and caches of its own."""
    position, orientation = OBJECT_SOURCES[task]
    attributes: dict[str, Any] = {
        "_fast_task": task,
        "_fast_task_reward": staticmethod(TASK_REWARDS[task]) if task in TASK_REWARDS else None,
        "_fast_position": position,
        "_fast_orientation": orientation,
        "_hand_resets": HandResets(),
        "_fast_ids": {},
    }
    if task in TASK_STATES:
        attributes["evaluate_state"] = TASK_STATES[task]
    if cls._gripper_caging_reward is SawyerXYZEnv._gripper_caging_reward:
        attributes["_gripper_caging_reward"] = gripper_caging_reward  # soccer has its own: kept
    if cls._get_id_main_object is SawyerXYZEnv._get_id_main_object:
        attributes["_get_id_main_object"] = _main_object_id  # "objGeom", looked up once
    return type(f"Fast{cls.__name__}", (FastStep, cls), attributes)
