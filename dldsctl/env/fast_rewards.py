"""Metaworld's reward helpers on plain floats, for the fast env step (``dldsctl.env.fast``).

``metaworld.utils.reward_utils`` computes a scalar tolerance through ``np.where`` and 0-d
arrays, ~25 µs a call, several calls an env step. The same formulas on Python floats give the
same doubles: every operation here is one IEEE operation that NumPy performs alike (``+``,
``*``, ``/``, ``sqrt``, comparisons). A square is ``math.pow(y, 2)``, as NumPy's scalar ``y ** 2``
computes it (C's ``pow``, which differs from ``y * y`` in the last bit about once in a thousand
calls), and the Gaussian sigmoid's ``exp`` is NumPy's own. Anything else goes to Metaworld's
function.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Hashable
from typing import Any, TypeVar

import numpy as np

T = TypeVar("T")


def per_episode(env: Any, key: Hashable, compute: Callable[[], T]) -> T:
    """``compute()`` once per episode of the fast ``env``, which empties the store at every
    reset: for a reward's terms that read only what a reset fixes (the object's and the hand's
    start, the target), so that each step need not compute them again."""
    store = env._fast_episode
    try:
        return store[key]
    except KeyError:
        value = store[key] = compute()
        return value


def pads_y(env: Any) -> tuple[float, float]:
    """The y of the gripper's left and right pads (the bodies' positions, as ``get_body_com``)."""
    xpos = env.data.xpos
    return float(xpos[env._ids("body", "leftpad"), 1]), float(xpos[env._ids("body", "rightpad"), 1])


def vector_norm(v: np.ndarray) -> float:
    """``np.linalg.norm`` of a float vector: the square root of the same BLAS dot product."""
    return math.sqrt(v.dot(v))


def tolerance(
    x: float,
    bounds: tuple[float, float] = (0.0, 0.0),
    margin: float = 0.0,
    sigmoid: str = "gaussian",
    value_at_margin: float = 0.1,
) -> float:
    """``reward_utils.tolerance`` of a scalar: 1 inside ``bounds``, a sigmoid of the distance
    in units of ``margin`` outside."""
    if sigmoid == "long_tail" and value_at_margin == _VALUE_AT_MARGIN:
        return long_tail(x, bounds[0], bounds[1], margin)
    if sigmoid != "gaussian":
        from metaworld.utils import reward_utils

        return reward_utils.tolerance(x, bounds, margin, sigmoid, value_at_margin)
    settled, d = _distance(x, bounds[0], bounds[1], margin)
    if settled is not None:
        return settled
    if not 0 < value_at_margin < 1:
        raise ValueError(f"`value_at_1` must be strictly between 0 and 1, got {value_at_margin}.")
    scale = float(np.sqrt(-2 * np.log(value_at_margin)))
    return float(np.exp(-0.5 * math.pow(d * scale, 2)))


#: The value at the margin that every Metaworld reward asks for (``tolerance``'s default).
_VALUE_AT_MARGIN = 0.1
#: The long-tail sigmoid's scale at that value, as ``tolerance`` computes it at every call.
_LONG_TAIL_SCALE = math.sqrt(1 / _VALUE_AT_MARGIN - 1)


def long_tail(x: float, lower: float, upper: float, margin: float) -> float:
    """``tolerance(x, bounds=(lower, upper), margin=margin, sigmoid="long_tail")``, the same
    double, without the keyword call and the sigmoid's dispatch (several calls an env step)."""
    settled, d = _distance(x, lower, upper, margin)
    if settled is not None:
        return settled
    return 1 / (math.pow(d * _LONG_TAIL_SCALE, 2) + 1)


def _distance(x: float, lower: float, upper: float, margin: float) -> tuple[float | None, float]:
    """``tolerance``'s checks and its part before the sigmoid: (the result, 0.0) where no sigmoid
    decides it (inside the bounds, or a zero margin), else (None, the distance from the bounds
    in units of ``margin``)."""
    x = float(x)
    if lower > upper:
        raise ValueError("Lower bound must be <= upper bound.")
    if margin < 0:
        raise ValueError(f"`margin` must be non-negative. Current value: {margin}")
    in_bounds = lower <= x and x <= upper
    if margin == 0:
        return (1.0 if in_bounds else 0.0), 0.0
    if in_bounds:
        return 1.0, 0.0
    return None, (lower - x if x < lower else x - upper) / float(margin)


def hamacher_product(a: float, b: float) -> float:
    """``reward_utils.hamacher_product``: (a·b) / (a + b − a·b), 0 when both are 0."""
    if not ((0.0 <= a <= 1.0) and (0.0 <= b <= 1.0)):
        raise ValueError(f"a ({a}) and b ({b}) must range between 0 and 1")
    denominator = a + b - (a * b)
    return ((a * b) / denominator) if denominator > 0 else 0


def gripper_caging_reward(
    env: Any,
    action: np.ndarray,
    obj_pos: np.ndarray,
    obj_radius: float,
    pad_success_thresh: float,
    object_reach_radius: float,
    xz_thresh: float,
    desired_gripper_effort: float = 1.0,
    high_density: bool = False,
    medium_density: bool = False,
    tcp: np.ndarray | None = None,
) -> float:
    """``SawyerXYZEnv._gripper_caging_reward``, term for term, on floats (``tcp``: the
    ``tcp_center`` when the caller has it)."""
    assert env.obj_init_pos is not None, "`obj_init_pos` must be initialized"
    if high_density and medium_density:
        raise ValueError("Can only be either high_density or medium_density")
    init_y, caging_xz_margin = per_episode(
        env, ("caging", xz_thresh), lambda: _caging_start(env, xz_thresh)
    )
    obj_y = float(obj_pos[1])
    caging_lr = [
        long_tail(
            abs(pad - obj_y),
            obj_radius,
            pad_success_thresh,
            abs(abs(pad - init_y) - pad_success_thresh),
        )
        for pad in pads_y(env)
    ]
    caging_y = hamacher_product(*caging_lr)
    if tcp is None:
        tcp = env.tcp_center
    gap = tcp - obj_pos
    caging_xz = long_tail(vector_norm(gap[_XZ]), 0, xz_thresh, caging_xz_margin)
    gripper_closed = min(max(0, action[-1]), desired_gripper_effort) / desired_gripper_effort
    caging = hamacher_product(caging_y, caging_xz)
    gripping = gripper_closed if caging > 0.97 else 0.0
    caging_and_gripping = hamacher_product(caging, gripping)
    if high_density:
        caging_and_gripping = (caging_and_gripping + caging) / 2
    if medium_density:
        reach_margin = per_episode(
            env,
            ("reach margin", object_reach_radius),
            lambda: abs(vector_norm(env.obj_init_pos - env.init_tcp) - object_reach_radius),
        )
        reach = long_tail(vector_norm(obj_pos - tcp), 0, object_reach_radius, reach_margin)
        caging_and_gripping = (caging_and_gripping + reach) / 2
    return caging_and_gripping


#: The x and z of a 3-vector, as the caging reward indexes them.
_XZ = [0, 2]


def _caging_start(env: Any, xz_thresh: float) -> tuple[float, float]:
    """The caging reward's terms that a reset fixes: the object's start y and the xz margin."""
    init_gap = env.obj_init_pos[_XZ] - env.init_tcp[_XZ]
    return float(env.obj_init_pos[1]), vector_norm(init_gap) - xz_thresh
