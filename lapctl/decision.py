r"""The move decision: thresholds ``T_l, T_h, T_x, T_y`` with hysteresis (the paper's Fig. 4).

The arm starts moving when a feature crosses a threshold,

.. math::

    s < T_l \;\lor\; s > T_h \;\lor\; |x - x_0| > T_x \;\lor\; |y - y_0| > T_y ,

and, once moving, stops only when every feature is back inside the tolerance
box, :math:`|i - i_0| \le t_i / 2` (the environment's success box). The gap
between the two is the hysteresis band that keeps measurement noise from
switching the arm on and off.

Default values, derived from the task spec (:class:`lapctl.task.TaskSpec`,
full widths): target :math:`(x_0, y_0, s_0) = (0, 0, 0.15)`, tolerance
:math:`t = (0.2, 0.2, 0.06)` and failure :math:`m = (1.8, 1.8, 0.2)` for
:math:`(x, y, s)`.

* The thresholds sit at :data:`DEFAULT_BAND` = 1.5 times the tolerance
  half-widths, :math:`T_{x,y} = 1.5\,t_{x,y}/2` and
  :math:`T_{l,h} = s_0 \mp 1.5\,t_s/2`:
  :math:`T_x = T_y = 1.5 \cdot 0.1 = 0.15` and
  :math:`T_{l,h} = 0.15 \mp 1.5 \cdot 0.03 = 0.105, 0.195`
  (:meth:`Thresholds.from_task`; binary rounding noise is removed, so round
  widths give round thresholds).
* The band beyond the tolerance border is then :math:`t_i / 4` (0.05 in
  position, 3.2 px at 128 px; 0.015 in size, 1.9 px of major axis). The
  tracker's errors on synthetic frames are a small fraction of that (centre
  well below 1 px, size a few per cent; ``benchmarks/perf_vision.py``), so
  noise alone does not start the arm.
* The thresholds stay far from the failure border :math:`m_i / 2`
  (0.9 in position, 0.1 in size): the arm starts at one sixth of the
  position failure distance and halfway to the size failure distance, which
  leaves several of the paper's steps (about 0.06 in position per 2° and
  about 0.015 in size per 10 mm) before failure.

>>> import numpy as np
>>> from lapctl.vision import InstrumentEstimate
>>> est = InstrumentEstimate(True, np.zeros(2), 30.0, features=np.array([0.0, 0.3, 0.15]))
>>> d = decide(est, Thresholds(), moving=False)
>>> d.move, d.violated, d.reason
(True, ('y',), 'start')
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from lapctl.errors import ConfigurationError
from lapctl.task import TaskSpec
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
#: The task's tolerance box, full widths for (x, y, size), from :class:`~lapctl.task.TaskSpec`.
DEFAULT_TOLERANCE: tuple[float, float, float] = (
    float(_SPEC.tolerance[0]),
    float(_SPEC.tolerance[1]),
    float(_SPEC.tolerance[2]),
)
#: Thresholds as a multiple of the tolerance half-widths.
DEFAULT_BAND = 1.5


def _finite(value: float, name: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise ConfigurationError(f"{name} must be a number, got {value!r}") from exc
    if not math.isfinite(v):
        raise ConfigurationError(f"{name} must be finite, got {value!r}")
    return v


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


_DEFAULT_T = _band_thresholds(DEFAULT_TOLERANCE, DEFAULT_SIZE_TARGET, DEFAULT_BAND)


@dataclass(frozen=True)
class Thresholds:
    """The move thresholds ``T_l, T_h, T_x, T_y`` and the tolerance box that stops motion.

    The defaults are :meth:`from_task` of the default :class:`~lapctl.task.TaskSpec`
    with ``band=1.5`` (see the module docstring).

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
            object.__setattr__(self, name, _finite(getattr(self, name), name))
        try:
            tol = tuple(_finite(t, "tolerance") for t in self.tolerance)
        except TypeError as exc:
            raise ConfigurationError(
                f"tolerance must be three full widths (t_x, t_y, t_size), got {self.tolerance!r}"
            ) from exc
        if len(tol) != 3 or any(t < 0 for t in tol):
            raise ConfigurationError(
                "tolerance must be three full widths >= 0 (t_x, t_y, t_size), "
                f"got {self.tolerance!r}"
            )
        object.__setattr__(self, "tolerance", tol)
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
            The thresholds (binary rounding noise removed: see the module docstring).

        Raises:
            ConfigurationError: When ``band < 1`` or the result is invalid.

        Example:
            >>> Thresholds.from_tolerance((0.1, 0.1, 0.04), band=2.0).T_x
            0.1
        """
        b = _finite(band, "band")
        if b < 1.0:
            raise ConfigurationError(
                f"band must be >= 1 (thresholds outside the box), got {band!r}"
            )
        try:
            tx, ty, ts = (_finite(t, "tolerance") for t in tolerance)
        except (TypeError, ValueError) as exc:
            raise ConfigurationError(f"tolerance must be three numbers, got {tolerance!r}") from exc
        s0 = _finite(size_target, "size_target")
        T_l, T_h, T_x, T_y = _band_thresholds((tx, ty, ts), s0, b)
        return cls(
            T_l=T_l,
            T_h=T_h,
            T_x=T_x,
            T_y=T_y,
            x_target=x_target,
            y_target=y_target,
            size_target=s0,
            tolerance=(tx, ty, ts),
        )

    @classmethod
    def from_task(cls, spec: TaskSpec, *, band: float = DEFAULT_BAND) -> Thresholds:
        """Thresholds at ``band`` times the half-widths of ``spec``'s tolerance box, around its target.

        Example:
            >>> Thresholds.from_task(TaskSpec()) == Thresholds()
            True
        """
        if not isinstance(spec, TaskSpec):
            raise ConfigurationError(f"spec must be a TaskSpec, got {type(spec).__name__}")
        t = spec.tolerance
        return cls.from_tolerance(
            (float(t[0]), float(t[1]), float(t[2])),
            size_target=float(spec.target[2]),
            band=band,
            x_target=float(spec.target[0]),
            y_target=float(spec.target[1]),
        )

    @property
    def target(self) -> tuple[float, float, float]:
        """``(x0, y0, s0)``."""
        return (self.x_target, self.y_target, self.size_target)

    @property
    def half_tolerance(self) -> tuple[float, float, float]:
        """Tolerance half-widths ``t_i / 2``."""
        t = self.tolerance
        return (t[0] / 2, t[1] / 2, t[2] / 2)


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


def decide(estimate: InstrumentEstimate, thresholds: Thresholds, moving: bool) -> MoveDecision:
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
        estimate: The :class:`~lapctl.vision.InstrumentEstimate` of this frame
            (from a tracker, or :meth:`~lapctl.vision.InstrumentEstimate.from_features`
            for ground truth).
        thresholds: The thresholds and tolerance box.
        moving: Whether the arm was moving at the previous step.

    Returns:
        The decision; feed ``decision.move`` back as ``moving`` next step.

    Raises:
        ConfigurationError: When ``estimate`` is not an
            :class:`~lapctl.vision.InstrumentEstimate`, ``thresholds`` is not a
            :class:`Thresholds` or ``moving`` is not a bool.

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
    if not isinstance(estimate, InstrumentEstimate):
        raise ConfigurationError(
            f"estimate must be an InstrumentEstimate, got {type(estimate).__name__}"
        )
    if not estimate.found:
        return MoveDecision(False, (), "lost", np.zeros(3))
    f = estimate.features  # three finite numbers: InstrumentEstimate checks them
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

    def update(self, estimate: InstrumentEstimate) -> MoveDecision:
        """Decide for this step and remember the outcome."""
        decision = decide(estimate, self._thresholds, self._moving)
        self._moving = decision.move
        return decision
