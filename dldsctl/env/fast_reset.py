"""The fast env reset: stock Metaworld's reset state without simulating the hand's reset twice.

``SawyerXYZEnv.reset`` calls the task's ``reset_model`` twice: once directly, then again inside
gymnasium's ``MujocoEnv.reset`` after ``mj_resetData``. Each call starts with ``_reset_hand``:
50 env steps of physics (250 MuJoCo steps, as much as half an episode) that drive the mocap
to the hand's start. Of those two hand resets:

- the first one's physics is erased by ``mj_resetData`` (which zeros every field of mjData);
  what survives of the first call is its edits of the model (object bodies and goal sites
  moved to the new goal variation), and these read no state that its physics changes: the
  rand vec is frozen by ``set_task`` and the bodies they read are fixed to the world;
- the second one starts from the state ``mj_resetData`` leaves, which depends on the model
  alone, so its outcome is a function of the model's mutable arrays (what a goal variation
  edits) and the hand's start.

``HandResets`` therefore skips the first hand reset's physics (``ERASED``: only the kinematics
that the rest of ``reset_model`` may read) and, for the second (``CANONICAL``), keeps the state
that the physics left, keyed by those model arrays: MuJoCo's integration state (everything the
next step depends on, ``mjSTATE_INTEGRATION``) and the position-dependent arrays that
``reset_model`` and the first observation read before the next ``mj_forward``. A reset whose
key was seen before restores them instead of simulating. ``tests/test_fast_env.py`` checks the
outcome against the stock reset to the bit: the observation, the integration state, the body
and geom frames, and every step after it.

What differs until the first step's ``mj_forward`` recomputes it, and nothing reads: the
arrays of velocities, forces and inertia that no reset or observation uses (stock leaves them
from its hand reset where no ``mj_forward`` follows it, as on faucet-open; here they are as
``mj_resetData`` leaves them), and on push the goal site's frame: push places the goal site
at the object's height, which stock's first call reads from the state its erased physics left
(the observation takes the goal from ``_target_pos``, not from the site).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

#: The first ``reset_model`` call of a reset: its physics is erased by ``mj_resetData``.
ERASED = "erased"
#: The second call: it starts from the state ``mj_resetData`` leaves.
CANONICAL = "canonical"
#: Everything a later MuJoCo step depends on (state, controls, mocap, warm start, time).
INTEGRATION = mujoco.mjtState.mjSTATE_INTEGRATION
#: The model arrays a goal variation (or ``reset_mocap_welds``) may edit that the physics
#: reads: the key of a reset. Sites are left out: they move nothing, and a goal site's first
#: placement in a reset can depend on the erased state (push places it at the object's
#: height), so keying on them would make nearly every reset a new one.
MODEL_KEY_FIELDS = ("body_pos", "body_quat", "geom_pos", "geom_quat", "geom_size", "eq_data")
#: mjData's position-dependent arrays, as the hand's reset physics leaves them (computed before
#: its last MuJoCo step): what ``reset_model``, the first observation and a render may read
#: before the next ``mj_forward`` recomputes them. The sites' frames are computed again on
#: restore, from the restored body frames and today's site placements, as MuJoCo does.
KINEMATICS = (
    "xpos",
    "xquat",
    "xmat",
    "xipos",
    "ximat",
    "geom_xpos",
    "geom_xmat",
    "cam_xpos",
    "cam_xmat",
    "light_xpos",
    "light_xdir",
)
#: Resets kept per env class; a run needs one per goal variation (50 per seed).
CAPACITY = 512


@dataclass(frozen=True)
class HandReset:
    """What ``_reset_hand``'s physics leaves in mjData, from the state ``mj_resetData`` leaves."""

    state: np.ndarray
    kinematics: tuple[np.ndarray, ...]

    @classmethod
    def of(cls, model: Any, data: Any) -> HandReset:
        state = np.empty(mujoco.mj_stateSize(model, INTEGRATION))
        mujoco.mj_getState(model, data, state, INTEGRATION)
        return cls(state, tuple(getattr(data, name).copy() for name in KINEMATICS))

    def restore(self, model: Any, data: Any) -> None:
        mujoco.mj_setState(model, data, self.state, INTEGRATION)
        for name, value in zip(KINEMATICS, self.kinematics, strict=True):
            np.copyto(getattr(data, name), value)
        for i in range(model.nsite):  # mj_kinematics' site frames
            mujoco.mj_local2Global(
                data,
                data.site_xpos[i],
                data.site_xmat[i],
                model.site_pos[i],
                model.site_quat[i],
                model.site_bodyid[i],
                model.site_sameframe[i],
            )


class HandResets:
    """The hand resets of one env class, keyed by the model's mutable arrays."""

    def __init__(self) -> None:
        self._resets: dict[bytes, HandReset] = {}

    @staticmethod
    def key(model: Any, hand_init_pos: np.ndarray, steps: int) -> bytes:
        parts = [getattr(model, name).tobytes() for name in MODEL_KEY_FIELDS]
        hand = np.asarray(hand_init_pos, dtype=np.float64).tobytes()
        return b"".join([*parts, hand, steps.to_bytes(8, "little")])

    def get(self, key: bytes) -> HandReset | None:
        return self._resets.get(key)

    def put(self, key: bytes, reset: HandReset) -> None:
        if len(self._resets) >= CAPACITY:
            self._resets.clear()
        self._resets[key] = reset
