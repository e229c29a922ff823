"""The threshold move decision with hysteresis (the paper's Fig. 4)."""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from lapctl.decision.move_decision import Bound, MoveDecision
from lapctl.decision.thresholds import Thresholds
from lapctl.errors import ConfigurationError

__all__ = ["decide", "EstimateLike"]


class EstimateLike(Protocol):
    """What :func:`decide` reads of an estimate (:class:`lapctl.vision.InstrumentEstimate`)."""

    @property
    def found(self) -> bool:
        """Whether the target was found."""
        ...

    @property
    def features(self) -> np.ndarray:
        """``(x, y, size)``."""
        ...


def _threshold_violations(f: np.ndarray, th: Thresholds) -> tuple[Bound, ...]:
    out: list[Bound] = []
    if abs(f[0] - th.x_target) > th.T_x:
        out.append("x")
    if abs(f[1] - th.y_target) > th.T_y:
        out.append("y")
    if f[2] < th.T_l:
        out.append("size_low")
    if f[2] > th.T_h:
        out.append("size_high")
    return tuple(out)


def _tolerance_violations(f: np.ndarray, th: Thresholds) -> tuple[Bound, ...]:
    hx, hy, hs = th.half_tolerance
    out: list[Bound] = []
    if abs(f[0] - th.x_target) > hx:
        out.append("x")
    if abs(f[1] - th.y_target) > hy:
        out.append("y")
    if f[2] < th.size_target - hs:
        out.append("size_low")
    if f[2] > th.size_target + hs:
        out.append("size_high")
    return tuple(out)


def decide(estimate: EstimateLike, thresholds: Thresholds, moving: bool) -> MoveDecision:
    """Decide whether the arm moves this step.

    * Lost estimate (``found`` false): ``move=False``, reason ``"lost"``: the
      arm holds still while the tracker searches the frame (it never raises).
    * Not moving: start (``"start"``) when a threshold is crossed strictly,
      ``s < T_l``, ``s > T_h``, ``|x - x0| > T_x`` or ``|y - y0| > T_y``;
      otherwise stay (``"idle"``). A feature exactly on a threshold does not start.
    * Moving: keep moving (``"continue"``) while any feature is outside the
      tolerance box, ``|i - i0| > t_i / 2``; stop (``"settled"``) when all are
      inside it (on the border counts as inside, as in the environment).

    Args:
        estimate: An :class:`~lapctl.vision.InstrumentEstimate` (anything with
            ``found`` and ``features``).
        thresholds: The thresholds and tolerance box.
        moving: Whether the arm was moving at the previous step.

    Returns:
        The decision; feed ``decision.move`` back as ``moving`` next step.

    Raises:
        ConfigurationError: When ``thresholds`` is not a :class:`Thresholds`,
            ``moving`` is not a bool, or a found estimate's features are not
            three finite numbers.

    Example:
        >>> import numpy as np
        >>> from lapctl.vision import InstrumentEstimate
        >>> th = Thresholds()
        >>> est = InstrumentEstimate(True, np.zeros(2), 19.2, features=np.array([0.12, 0.0, 0.15]))
        >>> decide(est, th, moving=False).reason  # 0.12 < T_x = 0.15
        'idle'
        >>> decide(est, th, moving=True).reason  # 0.12 > t_x / 2 = 0.1
        'continue'
        >>> decide(InstrumentEstimate.not_found(), th, moving=True).move
        False
    """
    if not isinstance(thresholds, Thresholds):
        raise ConfigurationError(
            f"thresholds must be a Thresholds, got {type(thresholds).__name__}"
        )
    if not isinstance(moving, (bool, np.bool_)):
        raise ConfigurationError(f"moving must be a bool, got {type(moving).__name__}")
    found: Any = getattr(estimate, "found", None)
    if not isinstance(found, (bool, np.bool_)):
        raise ConfigurationError(
            f"estimate must have a boolean 'found', got {type(estimate).__name__}"
        )
    if not found:
        return MoveDecision(False, (), "lost", np.zeros(3))
    try:
        f = np.asarray(getattr(estimate, "features", None), dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ConfigurationError("estimate.features must be three numbers (x, y, size)") from exc
    if f.shape != (3,) or not np.all(np.isfinite(f)):
        raise ConfigurationError(
            f"estimate.features must be three finite numbers (x, y, size), got {f!r}"
        )
    error = f - np.asarray(thresholds.target)
    if moving:
        outside = _tolerance_violations(f, thresholds)
        if outside:
            return MoveDecision(True, outside, "continue", error)
        return MoveDecision(False, (), "settled", error)
    crossed = _threshold_violations(f, thresholds)
    if crossed:
        return MoveDecision(True, crossed, "start", error)
    return MoveDecision(False, (), "idle", error)
