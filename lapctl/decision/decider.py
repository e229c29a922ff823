"""A small stateful wrapper of :func:`decide` that remembers whether the arm is moving."""

from __future__ import annotations

from lapctl.decision.move_decision import MoveDecision
from lapctl.decision.move_rule import EstimateLike, decide
from lapctl.decision.thresholds import Thresholds
from lapctl.errors import ConfigurationError

__all__ = ["MoveDecider"]


class MoveDecider:
    """Feed estimates one step at a time; the hysteresis state is kept for you.

    A lost estimate holds the arm (``move=False``) and also clears the moving
    state, so that motion resumes only when a threshold is crossed again.

    Args:
        thresholds: The thresholds; the defaults when ``None``.

    Example:
        >>> import numpy as np
        >>> from lapctl.vision import InstrumentEstimate
        >>> d = MoveDecider()
        >>> def est(x):
        ...     return InstrumentEstimate(True, np.zeros(2), 1.0, features=np.array([x, 0, 0.15]))
        >>> [d.update(est(x)).reason for x in (0.12, 0.2, 0.12, 0.05, 0.12)]
        ['idle', 'start', 'continue', 'settled', 'idle']
    """

    def __init__(self, thresholds: Thresholds | None = None) -> None:
        th = Thresholds() if thresholds is None else thresholds
        if not isinstance(th, Thresholds):
            raise ConfigurationError(f"thresholds must be a Thresholds, got {type(th).__name__}")
        self._thresholds = th
        self._moving = False

    @property
    def thresholds(self) -> Thresholds:
        """The thresholds in use."""
        return self._thresholds

    @property
    def moving(self) -> bool:
        """Whether the last decision was to move."""
        return self._moving

    def reset(self) -> None:
        """Forget the moving state (e.g. at the start of an episode)."""
        self._moving = False

    def update(self, estimate: EstimateLike) -> MoveDecision:
        """Decide for this step and remember the outcome."""
        decision = decide(estimate, self._thresholds, self._moving)
        self._moving = decision.move
        return decision
