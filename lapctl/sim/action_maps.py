"""How an environment action becomes a step of the scope coordinates: discrete or continuous.

A separate class per mode (no mode flag inside the env): the env asks its
action map for the Gymnasium space and for the step (pan, tilt, roll,
insertion) of an action: joints 5–8 of ``lapctl-8``, the scope coordinates of
a serial arm (:mod:`lapctl.kinematics.actions`).

With ``roll=True`` the discrete space is, in order, the paper's six actions
(0–5), the hold action (:data:`lapctl.task.HOLD_ACTION`, 6, where the task has
one), then roll+ and roll− (:data:`lapctl.kinematics.ROLL_ACTIONS`): so the
hold action keeps its index, and a controller that never rolls keeps its
meaning. The continuous action gains roll as its fourth component.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from lapctl._validation import as_real_array
from lapctl.errors import ActionError
from lapctl.kinematics.actions import (
    CONTINUOUS_JOINTS,
    CONTINUOUS_JOINTS_ROLL,
    DISCRETE_ACTIONS,
    ROLL_ACTIONS,
    STEP_LIMITS_ROLL,
    JointStep,
)

__all__ = ["DiscreteActionMap", "ContinuousActionMap"]


class DiscreteActionMap:
    """The paper's six actions (joint5 ±2°, joint6 ±2°, joint8 ±10 mm), hold and roll if asked.

    Args:
        with_hold: Add action 6, "hold" (no motion), as in the tracking task.
        roll: Add roll+ and roll− (joint7 ±5°) after the others.
    """

    def __init__(self, with_hold: bool = False, roll: bool = False) -> None:
        self.with_hold = with_hold
        self.roll = roll
        names = [a.name for a in DISCRETE_ACTIONS]  # hold then sits at HOLD_ACTION (6)
        if with_hold:
            names.append("hold")
        #: The step of each action (``None``: hold), in the order of the space.
        self._steps: list[JointStep | None] = list(DISCRETE_ACTIONS) + ([None] if with_hold else [])
        if roll:
            names.extend(a.name for a in ROLL_ACTIONS)
            self._steps.extend(ROLL_ACTIONS)
        #: The actions' names in the order of the space.
        self.names: tuple[str, ...] = tuple(names)
        #: Indices of roll+ and roll− (empty without roll).
        self.roll_actions: tuple[int, ...] = (len(names) - 2, len(names) - 1) if roll else ()
        self.space = spaces.Discrete(len(names))

    def delta(self, action: Any) -> np.ndarray:
        """Scope-coordinate step (4,) of ``action``; raises :class:`ActionError` outside the space."""
        if isinstance(action, np.ndarray) and action.shape == ():
            action = action.item()
        if isinstance(action, bool) or not isinstance(action, (int, np.integer)):
            raise ActionError(
                f"discrete action must be an integer in 0..{self.space.n - 1}, got {action!r}"
            )
        a = int(action)
        if not 0 <= a < self.space.n:
            raise ActionError(f"discrete action must be in 0..{self.space.n - 1}, got {a}")
        d = np.zeros(4)
        step = self._steps[a]
        if step is not None:
            d[step.joint_index] = step.delta
        return d


class ContinuousActionMap:
    """Box(-1, 1, (3,)) scaled to the per-step limits ±2°, ±2°, ±10 mm; with roll (4,), + ±5°.

    Args:
        roll: Add the fourth component, roll (joint7), scaled to ±5°.
    """

    def __init__(self, roll: bool = False) -> None:
        self.roll = roll
        self._joints = np.array(CONTINUOUS_JOINTS_ROLL if roll else CONTINUOUS_JOINTS)
        self._scale = STEP_LIMITS_ROLL[self._joints]
        n = len(self._joints)
        self.space = spaces.Box(-1.0, 1.0, shape=(n,), dtype=np.float32)

    def delta(self, action: Any) -> np.ndarray:
        """Scope-coordinate step (4,) of ``action``; raises :class:`ActionError` outside the space."""
        n = len(self._joints)
        a = as_real_array(action, "continuous action", ActionError, f"{n} numbers in [-1, 1]")
        if a.shape != (n,):
            raise ActionError(f"continuous action must have shape ({n},), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ActionError(f"continuous action must be finite, got {a.tolist()}")
        if np.any(np.abs(a) > 1.0 + 1e-6):
            raise ActionError(f"continuous action must lie in [-1, 1], got {a.tolist()}")
        d = np.zeros(4)
        d[self._joints] = np.clip(a, -1.0, 1.0) * self._scale
        return d
