r"""Movement thresholds of the paper's Fig. 4, with the tolerance box they release into.

The arm starts moving when a feature crosses a threshold,

.. math::

    s < T_l \;\lor\; s > T_h \;\lor\; |x - x_0| > T_x \;\lor\; |y - y_0| > T_y ,

and, once moving, stops only when every feature is back inside the tolerance
box, :math:`|i - i_0| \le t_i / 2` (the environment's success box). The gap
between the two is the hysteresis band that keeps measurement noise from
switching the arm on and off.

Default values, against the environment's boxes (full widths, DESIGN.md):
target size :math:`s_0 = 0.15`, tolerance :math:`t = (0.2, 0.2, 0.06)` and
failure :math:`m = (1.8, 1.8, 0.2)` for :math:`(x, y, s)`.

* The thresholds sit at 1.5 times the tolerance half-widths:
  :math:`T_x = T_y = 1.5 \cdot 0.1 = 0.15` and
  :math:`T_{l,h} = s_0 \mp 1.5 \cdot 0.03 = 0.105, 0.195`.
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
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from lapctl.errors import ConfigurationError

__all__ = ["Thresholds", "DEFAULT_SIZE_TARGET", "DEFAULT_TOLERANCE", "DEFAULT_BAND"]

#: The environment's target size (major axis / image width).
DEFAULT_SIZE_TARGET = 0.15
#: The environment's tolerance box, full widths for (x, y, size).
DEFAULT_TOLERANCE = (0.2, 0.2, 0.06)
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


@dataclass(frozen=True)
class Thresholds:
    """The move thresholds ``T_l, T_h, T_x, T_y`` and the tolerance box that stops motion.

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

    The defaults are :meth:`from_tolerance` of the environment's box with
    ``band=1.5``, written out as round numbers.

    Example:
        >>> th = Thresholds()
        >>> th.T_x, round(th.T_l, 3), round(th.T_h, 3)
        (0.15, 0.105, 0.195)
    """

    T_l: float = 0.105
    T_h: float = 0.195
    T_x: float = 0.15
    T_y: float = 0.15
    x_target: float = 0.0
    y_target: float = 0.0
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
            if value < h:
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
            The thresholds.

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
        return cls(
            T_l=s0 - b * ts / 2,
            T_h=s0 + b * ts / 2,
            T_x=b * tx / 2,
            T_y=b * ty / 2,
            x_target=x_target,
            y_target=y_target,
            size_target=s0,
            tolerance=(tx, ty, ts),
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
