r"""The move decision: thresholds ``T_l, T_h, T_x, T_y`` with hysteresis (the paper's Fig. 4).

The arm starts moving when a feature crosses a threshold,

.. math::

    s < T_l \;\lor\; s > T_h \;\lor\; |x - x_0| > T_x \;\lor\; |y - y_0| > T_y ,

and, once moving, stops only when every feature is back inside the tolerance
box, :math:`|i - i_0| \le t_i / 2` (the environment's success box). The gap
between the two is the hysteresis band that keeps measurement noise from
switching the arm on and off.

The defaults are derived from :class:`lapctl.task.TaskSpec` at :data:`DEFAULT_BAND`
times the tolerance half-widths; the docs page "The move decision" gives the values
and the reasons for them.

>>> import numpy as np
>>> from lapctl.vision import InstrumentEstimate
>>> est = InstrumentEstimate(True, np.zeros(2), 30.0, features=np.array([0.0, 0.3, 0.15]))
>>> d = decide(est, Thresholds(), moving=False)
>>> d.move, d.violated, d.reason
(True, ('y',), 'start')

Two instruments: pass the pair of estimates ``(left, right)`` and the pair task's
thresholds, :meth:`Thresholds.from_task` of :data:`lapctl.task.PAIR_TASK`; the
decision is taken on their :func:`~lapctl.task.pair_features` (the spread in
place of the size), and a lost instrument is named:

>>> from lapctl.task import PAIR_TASK
>>> pair_th = Thresholds.from_task(PAIR_TASK)
>>> left = InstrumentEstimate.from_features([-0.5, 0.0, 0.15], 128)
>>> right = InstrumentEstimate.from_features([0.5, 0.3, 0.15], 128)
>>> decide((left, right), pair_th, moving=False).reason  # my = 0.15: on T_y, not beyond
'idle'
>>> d = decide((left, InstrumentEstimate.not_found()), pair_th, moving=True)
>>> d.move, d.reason, d.lost
(False, 'lost', ('right',))
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence, Set
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from lapctl._validation import finite
from lapctl.errors import ConfigurationError
from lapctl.task import INSTRUMENT_NAMES, TaskSpec, pair_features
from lapctl.vision.estimate import InstrumentEstimate

__all__ = [
    "Thresholds",
    "decide",
    "MoveDecision",
    "MoveDecider",
    "Reason",
    "Bound",
    "DEFAULT_BAND",
    "DEFAULT_SIZE_TARGET",
    "DEFAULT_TOLERANCE",
]

_SPEC = TaskSpec()
#: The task's target size (major axis / image width), from :class:`~lapctl.task.TaskSpec`.
DEFAULT_SIZE_TARGET: float = float(_SPEC.target[2])
#: Thresholds as a multiple of the tolerance half-widths.
DEFAULT_BAND = 1.5


def _tolerance(value: Any) -> tuple[float, float, float]:
    """``value`` as three finite full widths >= 0 (ConfigurationError else)."""
    try:  # a mapping or a set has no order of (t_x, t_y, t_size)
        tol = (
            ()
            if isinstance(value, (Mapping, Set, str))
            else tuple(finite(t, "tolerance", numbers_only=True) for t in value)
        )
    except TypeError:  # not iterable
        tol = ()
    if len(tol) != 3 or min(tol) < 0:
        raise ConfigurationError(
            f"tolerance must be three full widths >= 0 (t_x, t_y, t_size), got {value!r}"
        )
    return (tol[0], tol[1], tol[2])


def _snap(value: float) -> float:
    """``value`` without binary rounding noise: the nearest 12-decimal number if it is that close.

    ``1.5 * 0.2 / 2`` is 0.15000000000000002 in binary; the threshold is 0.15.
    A value farther than that from 12 decimals is returned as it is.
    """
    r = round(value, 12)
    return r if abs(r - value) <= 4 * math.ulp(value) else value


def _band_thresholds(
    tolerance: tuple[float, float, float], size_target: float, band: float
) -> tuple[float, float, float, float]:
    """``(T_l, T_h, T_x, T_y)`` at ``band`` times the tolerance half-widths."""
    tx, ty, ts = tolerance
    return (
        _snap(size_target - band * ts / 2),
        _snap(size_target + band * ts / 2),
        _snap(band * tx / 2),
        _snap(band * ty / 2),
    )


#: The task's tolerance box, full widths for (x, y, size), from :class:`~lapctl.task.TaskSpec`.
DEFAULT_TOLERANCE = _tolerance(_SPEC.tolerance)
_DEFAULT_T = _band_thresholds(DEFAULT_TOLERANCE, DEFAULT_SIZE_TARGET, DEFAULT_BAND)


@dataclass(frozen=True)
class Thresholds:
    """The move thresholds ``T_l, T_h, T_x, T_y`` and the tolerance box that stops motion.

    The defaults are :meth:`from_task` of the default :class:`~lapctl.task.TaskSpec`.

    Args:
        T_l: Start moving when the size is below this.
        T_h: Start moving when the size is above this.
        T_x: Start moving when ``|x - x0|`` exceeds this.
        T_y: Start moving when ``|y - y0|`` exceeds this.
        x_target: ``x0``.
        y_target: ``y0``.
        size_target: ``s0``.
        tolerance: Full widths ``(t_x, t_y, t_size)`` of the box that stops motion.

    Raises:
        ConfigurationError: When a value is not finite, a threshold lies inside
            the tolerance box (no hysteresis), or ``0 < T_l < s0 < T_h`` fails.

    Example:
        >>> th = Thresholds()
        >>> th.T_x, th.T_l, th.T_h
        (0.15, 0.105, 0.195)
    """

    T_l: float = _DEFAULT_T[0]
    T_h: float = _DEFAULT_T[1]
    T_x: float = _DEFAULT_T[2]
    T_y: float = _DEFAULT_T[3]
    x_target: float = float(_SPEC.target[0])
    y_target: float = float(_SPEC.target[1])
    size_target: float = DEFAULT_SIZE_TARGET
    tolerance: tuple[float, float, float] = DEFAULT_TOLERANCE

    def __post_init__(self) -> None:
        for name in ("T_l", "T_h", "T_x", "T_y", "x_target", "y_target", "size_target"):
            object.__setattr__(self, name, finite(getattr(self, name), name, numbers_only=True))
        object.__setattr__(self, "tolerance", _tolerance(self.tolerance))
        if not 0.0 < self.T_l < self.size_target < self.T_h:
            raise ConfigurationError(
                f"need 0 < T_l < size_target < T_h, got T_l={self.T_l}, "
                f"size_target={self.size_target}, T_h={self.T_h}"
            )
        half = self.half_tolerance
        checks = (
            ("T_x", self.T_x, half[0]),
            ("T_y", self.T_y, half[1]),
            ("size_target - T_l", self.size_target - self.T_l, half[2]),
            ("T_h - size_target", self.T_h - self.size_target, half[2]),
        )
        for name, value, h in checks:
            if value < h - 4 * math.ulp(h):  # binary noise of round numbers is not "inside"
                raise ConfigurationError(
                    f"{name} = {value:g} lies inside the tolerance half-width {h:g}: "
                    "motion would start inside the box that stops it (no hysteresis)"
                )

    @classmethod
    def from_tolerance(
        cls,
        tolerance: tuple[float, float, float] = DEFAULT_TOLERANCE,
        *,
        size_target: float = DEFAULT_SIZE_TARGET,
        band: float = DEFAULT_BAND,
        x_target: float = 0.0,
        y_target: float = 0.0,
    ) -> Thresholds:
        """Thresholds at ``band`` times the tolerance half-widths around the target.

        Args:
            tolerance: Full widths ``(t_x, t_y, t_size)``.
            size_target: ``s0``.
            band: Multiple of the half-widths, ``>= 1`` (1 = no hysteresis).
            x_target: ``x0``.
            y_target: ``y0``.

        Returns:
            The thresholds (binary rounding noise removed: round widths give round values).

        Raises:
            ConfigurationError: When ``band < 1`` or the result is invalid.

        Example:
            >>> Thresholds.from_tolerance((0.1, 0.1, 0.04), band=2.0).T_x
            0.1
        """
        b = finite(band, "band", numbers_only=True)
        if b < 1.0:
            raise ConfigurationError(
                f"band must be >= 1 (thresholds outside the box), got {band!r}"
            )
        tol = _tolerance(tolerance)
        s0 = finite(size_target, "size_target", numbers_only=True)
        T_l, T_h, T_x, T_y = _band_thresholds(tol, s0, b)
        return cls(T_l, T_h, T_x, T_y, x_target, y_target, s0, tol)

    @classmethod
    def from_task(cls, spec: TaskSpec, *, band: float = DEFAULT_BAND) -> Thresholds:
        """Thresholds at ``band`` times the half-widths of ``spec``'s tolerance box, around its target.

        Example:
            >>> Thresholds.from_task(TaskSpec()) == Thresholds()
            True
        """
        if not isinstance(spec, TaskSpec):
            raise ConfigurationError(f"spec must be a TaskSpec, got {type(spec).__name__}")
        x0, y0, s0 = spec.target.tolist()
        t = tuple(spec.tolerance.tolist())
        return cls.from_tolerance(t, size_target=s0, band=band, x_target=x0, y_target=y0)

    @property
    def target(self) -> tuple[float, float, float]:
        """``(x0, y0, s0)``."""
        return (self.x_target, self.y_target, self.size_target)

    @property
    def half_tolerance(self) -> tuple[float, float, float]:
        """Tolerance half-widths ``t_i / 2``."""
        t = self.tolerance
        return (t[0] / 2, t[1] / 2, t[2] / 2)


#: Why the decision was taken (see :func:`decide`).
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
            zeros for ``"lost"``. For a pair, of its features ``(mx, my, spread)``.
        lost: For ``"lost"``, the instruments not found (``"left"``, ``"right"``,
            both for a pair; empty for one instrument); empty otherwise.
    """

    move: bool
    violated: tuple[Bound, ...]
    reason: Reason
    error: np.ndarray
    lost: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        err = np.array(self.error, dtype=np.float64, copy=True)
        err.setflags(write=False)
        object.__setattr__(self, "error", err)
        object.__setattr__(self, "move", bool(self.move))
        object.__setattr__(self, "violated", tuple(self.violated))
        object.__setattr__(self, "lost", tuple(self.lost))


def _violations(
    f: np.ndarray, th: Thresholds, half_x: float, half_y: float, low: float, high: float
) -> tuple[Bound, ...]:
    checks: tuple[tuple[Bound, bool], ...] = (
        ("x", abs(f[0] - th.x_target) > half_x),
        ("y", abs(f[1] - th.y_target) > half_y),
        ("size_low", f[2] < low),
        ("size_high", f[2] > high),
    )
    return tuple(name for name, crossed in checks if crossed)


def _pair_estimate(
    estimate: Sequence[Any],
) -> tuple[InstrumentEstimate | None, tuple[str, ...]]:
    """The pair's estimate (its features :func:`~lapctl.task.pair_features`) or who is lost."""
    if len(estimate) != 2 or not all(isinstance(e, InstrumentEstimate) for e in estimate):
        raise ConfigurationError(
            "a pair estimate must be two InstrumentEstimates (left, right), got "
            f"{[type(e).__name__ for e in estimate]}"
        )
    lost = tuple(n for n, e in zip(INSTRUMENT_NAMES, estimate, strict=True) if not e.found)
    if lost:
        return None, lost
    f = pair_features(estimate[0].features, estimate[1].features)
    centre = (estimate[0].center + estimate[1].center) / 2
    return InstrumentEstimate(True, centre, 0.0, features=f), ()


def decide(
    estimate: InstrumentEstimate | Sequence[InstrumentEstimate],
    thresholds: Thresholds,
    moving: bool,
) -> MoveDecision:
    """Decide whether the arm moves this step.

    Not moving: ``"start"`` when a threshold is crossed strictly, else ``"idle"``.
    Moving: ``"continue"`` while a feature is outside the tolerance box (its border
    counts as inside), else ``"settled"``. Lost estimate: ``"lost"``, no motion.

    Args:
        estimate: The :class:`~lapctl.vision.InstrumentEstimate` of this frame
            (from a tracker, or :meth:`~lapctl.vision.InstrumentEstimate.from_features`
            for ground truth); or, with two instruments, the pair ``(left,
            right)``, decided on :func:`~lapctl.task.pair_features` (both must
            be found, else ``"lost"`` naming the missing ones in
            :attr:`MoveDecision.lost`). An estimate that already holds the
            pair's features is decided as one.
        thresholds: The thresholds and tolerance box.
        moving: Whether the arm was moving at the previous step.

    Returns:
        The decision; feed ``decision.move`` back as ``moving`` next step.

    Raises:
        ConfigurationError: When an argument is not of the type above.

    Example:
        >>> import numpy as np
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
    if isinstance(estimate, (tuple, list)):
        pair, lost = _pair_estimate(estimate)
        if pair is None:
            return MoveDecision(False, (), "lost", np.zeros(3), lost)
        estimate = pair
    if not isinstance(estimate, InstrumentEstimate):
        raise ConfigurationError(
            "estimate must be an InstrumentEstimate or a pair (left, right) of them, got "
            f"{type(estimate).__name__}"
        )
    if not estimate.found:
        return MoveDecision(False, (), "lost", np.zeros(3))
    f = estimate.features  # three finite numbers: InstrumentEstimate checks them
    error = f - np.asarray(thresholds.target)
    if moving:
        hx, hy, hs = thresholds.half_tolerance
        s0 = thresholds.size_target
        outside = _violations(f, thresholds, hx, hy, s0 - hs, s0 + hs)
        if outside:
            return MoveDecision(True, outside, "continue", error)
        return MoveDecision(False, (), "settled", error)
    th = thresholds
    crossed = _violations(f, th, th.T_x, th.T_y, th.T_l, th.T_h)
    if crossed:
        return MoveDecision(True, crossed, "start", error)
    return MoveDecision(False, (), "idle", error)


class MoveDecider:
    """Feed estimates one step at a time; the hysteresis state is kept for you.

    A lost estimate holds the arm (``move=False``) and also clears the moving
    state, so that motion resumes only when a threshold is crossed again.

    Args:
        thresholds: The thresholds; the defaults when ``None``.

    Example:
        >>> import numpy as np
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
    def moving(self) -> bool:
        """Whether the last decision was to move."""
        return self._moving

    def reset(self) -> None:
        """Forget the moving state (e.g. at the start of an episode)."""
        self._moving = False

    def update(self, estimate: InstrumentEstimate | Sequence[InstrumentEstimate]) -> MoveDecision:
        """Decide for this step and remember the outcome (one estimate, or a pair)."""
        decision = decide(estimate, self._thresholds, self._moving)
        self._moving = decision.move
        return decision
