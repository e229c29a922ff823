"""The result of the move decision."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

__all__ = ["MoveDecision", "Reason", "Bound"]

#: Why the decision was taken.
#:
#: * ``"start"``: not moving, a threshold is crossed: start moving.
#: * ``"continue"``: moving, some feature is still outside the tolerance box.
#: * ``"settled"``: moving, every feature is back inside the tolerance box: stop.
#: * ``"idle"``: not moving and no threshold crossed: stay still.
#: * ``"lost"``: the estimate was not found: hold the arm still.
Reason = Literal["start", "continue", "settled", "idle", "lost"]

#: Names of the bounds a decision can report as violated.
Bound = Literal["x", "y", "size_low", "size_high"]


@dataclass(frozen=True, eq=False)
class MoveDecision:
    """Whether the arm should move, and why.

    Attributes:
        move: Move the arm this step.
        violated: Bounds violated, in the order ``x, y, size_low, size_high``:
            the thresholds ``T`` for ``"start"`` and ``"idle"``, the tolerance
            box for ``"continue"`` and ``"settled"``; empty for ``"lost"``.
        reason: See :data:`Reason`.
        error: ``features - target`` ``(x - x0, y - y0, size - s0)``, read-only;
            zeros for ``"lost"``.
    """

    move: bool
    violated: tuple[Bound, ...]
    reason: Reason
    error: np.ndarray

    def __post_init__(self) -> None:
        err = np.array(self.error, dtype=np.float64, copy=True)
        err.setflags(write=False)
        object.__setattr__(self, "error", err)
        object.__setattr__(self, "move", bool(self.move))
        object.__setattr__(self, "violated", tuple(self.violated))
