"""The paper's six discrete joint actions and how to apply them within the limits."""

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
