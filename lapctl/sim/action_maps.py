"""How an environment action becomes a joint change: discrete or continuous.

A separate class per mode (no mode flag inside the env): the env asks its
action map for the Gymnasium space and for the joint step of an action.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from lapctl._validation import as_finite_vector
from lapctl.errors import ActionError
from lapctl.kinematics.actions import STEP_LIMITS, action_delta
from lapctl.task import HOLD_ACTION

__all__ = ["DiscreteActionMap", "ContinuousActionMap"]

_ACTIVE_STEPPED = np.array([0, 1, 3])  # joints 5, 6, 8


class DiscreteActionMap:
    """The paper's six actions (joint5 ±2°, joint6 ±2°, joint8 ±10 mm), plus hold if asked.

    Args:
        with_hold: Add action 6, "hold" (no motion), as in the tracking task.
    """

    def __init__(self, with_hold: bool = False) -> None:
        self.with_hold = with_hold
        self.space = spaces.Discrete(7 if with_hold else 6)

    def delta(self, action: Any) -> np.ndarray:
        """Joint change (4,) of ``action``; raises :class:`ActionError` outside the space."""
        if isinstance(action, np.ndarray) and action.shape == ():
            action = action.item()
        if isinstance(action, bool) or not isinstance(action, (int, np.integer)):
            raise ActionError(
                f"discrete action must be an integer in 0..{self.space.n - 1}, got {action!r}"
            )
        a = int(action)
        if not 0 <= a < self.space.n:
            raise ActionError(f"discrete action must be in 0..{self.space.n - 1}, got {a}")
        if self.with_hold and a == HOLD_ACTION:
            return np.zeros(4)
        return action_delta(a)


class ContinuousActionMap:
    """Box(-1, 1, (3,)) scaled to the same per-step limits: ±2°, ±2°, ±10 mm."""

    def __init__(self) -> None:
        self.space = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)

    def delta(self, action: Any) -> np.ndarray:
        """Joint change (4,) of ``action``; raises :class:`ActionError` outside the space."""
        a = as_finite_vector(action, 3, "continuous action", ActionError)
        if np.any(np.abs(a) > 1.0 + 1e-6):
            raise ActionError(f"continuous action must lie in [-1, 1], got {a.tolist()}")
        d = np.zeros(4)
        d[_ACTIVE_STEPPED] = np.clip(a, -1.0, 1.0) * STEP_LIMITS[_ACTIVE_STEPPED]
        return d
