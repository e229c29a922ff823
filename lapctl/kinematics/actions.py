"""The paper's six discrete joint actions, the roll actions, and how to apply them within the limits.

The actions are steps of the four scope coordinates (pan, tilt, roll,
insertion): on ``lapctl-8`` its joints 5–8, on a serial arm what
:class:`~lapctl.kinematics.RcmFollower` resolves into the arm's joints
(:mod:`lapctl.kinematics.serial_arm`). Roll (joint 7) is held unless an env
has ``roll=True``: then :data:`ROLL_ACTIONS` (±5°) join the discrete actions
and the continuous action gains a fourth component (:data:`CONTINUOUS_JOINTS_ROLL`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from lapctl.errors import ActionError
from lapctl.kinematics.arm import LaparoscopeArm

__all__ = [
    "JointStep",
    "DISCRETE_ACTIONS",
    "STEP_LIMITS",
    "STEP_ANGLE_RAD",
    "STEP_INSERTION_M",
    "STEP_ROLL_RAD",
    "STEP_LIMITS_ROLL",
    "ROLL_ACTIONS",
    "CONTINUOUS_JOINTS",
    "CONTINUOUS_JOINTS_ROLL",
    "ACTION_OF_STEP",
    "action_delta",
    "apply_action",
]

#: Per-step rotation of joints 5 and 6: 2 degrees (the paper).
STEP_ANGLE_RAD: float = float(np.deg2rad(2.0))
#: Per-step insertion of joint 8: 10 mm (the paper).
STEP_INSERTION_M: float = 0.010

#: Largest per-step change of each active joint (joint7, roll, is held).
STEP_LIMITS: np.ndarray = np.array([STEP_ANGLE_RAD, STEP_ANGLE_RAD, 0.0, STEP_INSERTION_M])
STEP_LIMITS.setflags(write=False)

#: Per-step roll of joint 7 (the scope coordinate roll) when roll is an action: 5 degrees.
STEP_ROLL_RAD: float = float(np.deg2rad(5.0))
#: :data:`STEP_LIMITS` with roll free (``roll=True``): ±2°, ±2°, ±5°, ±10 mm.
STEP_LIMITS_ROLL: np.ndarray = np.array(
    [STEP_ANGLE_RAD, STEP_ANGLE_RAD, STEP_ROLL_RAD, STEP_INSERTION_M]
)
STEP_LIMITS_ROLL.setflags(write=False)

#: The joints (indices into ``q``) of the continuous action's components, in order:
#: joint5, joint6, joint8 (the paper's three) ...
CONTINUOUS_JOINTS: tuple[int, ...] = (0, 1, 3)
#: ... and with ``roll=True`` joint7 as the fourth component (the first three keep their meaning).
CONTINUOUS_JOINTS_ROLL: tuple[int, ...] = (0, 1, 3, 2)


class JointStep(NamedTuple):
    """One discrete action: add ``delta`` to the active joint at ``joint_index``."""

    name: str
    joint_index: int
    delta: float


#: The six actions of the paper, in the order of the DQN's outputs.
DISCRETE_ACTIONS: tuple[JointStep, ...] = (
    JointStep("joint5+", 0, +STEP_ANGLE_RAD),
    JointStep("joint5-", 0, -STEP_ANGLE_RAD),
    JointStep("joint6+", 1, +STEP_ANGLE_RAD),
    JointStep("joint6-", 1, -STEP_ANGLE_RAD),
    JointStep("joint8+", 3, +STEP_INSERTION_M),
    JointStep("joint8-", 3, -STEP_INSERTION_M),
)

#: The discrete action (index into :data:`DISCRETE_ACTIONS`) of a (joint index, positive?)
#: step: how a controller that computes a joint step picks the paper's action for it.
ACTION_OF_STEP: dict[tuple[int, bool], int] = {
    (s.joint_index, s.delta > 0): i for i, s in enumerate(DISCRETE_ACTIONS)
}

#: The two roll actions of ``roll=True`` (joint7 ±5°); an env's discrete space puts them
#: after the paper's six and after the hold action where it has one
#: (:class:`lapctl.sim.action_maps.DiscreteActionMap`).
ROLL_ACTIONS: tuple[JointStep, ...] = (
    JointStep("roll+", 2, +STEP_ROLL_RAD),
    JointStep("roll-", 2, -STEP_ROLL_RAD),
)


def action_delta(action: int) -> np.ndarray:
    """Joint change (4,) of discrete action ``action`` (0–5).

    >>> action_delta(4).tolist()
    [0.0, 0.0, 0.0, 0.01]
    """
    if isinstance(action, bool) or not isinstance(action, (int, np.integer)):
        raise ActionError(f"a discrete action must be an integer 0-5, got {action!r}")
    if not 0 <= int(action) < len(DISCRETE_ACTIONS):
        raise ActionError(
            f"discrete action must be in 0..{len(DISCRETE_ACTIONS) - 1}, got {action}"
        )
    step = DISCRETE_ACTIONS[int(action)]
    delta = np.zeros(4)
    delta[step.joint_index] = step.delta
    return delta


def apply_action(arm: LaparoscopeArm, q: ArrayLike, action: int) -> np.ndarray:
    """Apply discrete action ``action`` to ``q`` and clip to the joint limits.

    >>> arm = LaparoscopeArm()
    >>> apply_action(arm, arm.home(), 5).round(3).tolist()
    [0.0, 0.0, 0.0, 0.04]
    """
    delta = action_delta(action)
    return np.clip(arm.check_within_limits(q) + delta, arm.lower, arm.upper)
