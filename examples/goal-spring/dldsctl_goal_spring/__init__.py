"""An example dldsctl plugin: ``goal-spring``, a policy family the paper does not have.

At each decision the network predicts one goal (relative to the hand, as dLDS's goals are), a
stiffness κ ∈ (0, gain_scale) and a grab effort per step; the hand follows the spring
ẏ = −κ (y − g) for the decision's k Euler steps. It is a dLDS with one unit whose matrix is
−κ I, chosen per decision instead of learnt globally: where dLDS's global units matter, it
should fall behind.

This module is what the entry point loads: it imports no torch, the policy class is named
by its module and imported only when a policy is built.
"""

from dldsctl.training.algos import K_STEP_OPTIONS, Algorithm

ALGORITHM = Algorithm(
    name="goal-spring",
    summary="example plugin: a goal and a stiffness per decision, ẏ = −κ (y − g) for k steps",
    family_name="dldsctl_goal_spring.policy:GoalSpringPolicy",
    options={**K_STEP_OPTIONS, "gain_scale": 1.0},
    meanings={"gain_scale": "largest stiffness κ of the goal spring, per env step (goal-spring)"},
)
