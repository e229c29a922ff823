"""The task's target features, tolerance box and failure box (DESIGN.md conventions).

The paper gives no numbers for its tolerances ``t_i`` and maximum errors ``m_i``;
the defaults here are chosen from the geometry of the simulated scope:

* One 2° step of joint 5 or 6 moves the marker by about 0.09 in normalised
  image coordinates at the target depth, so the position tolerance
  ``t_x = t_y = 0.2`` (±0.1, i.e. ±6.4 px at 128 px) is wider than one step and
  a controller can always land inside it.
* One 10 mm step of joint 8 changes the apparent size by +0.024 (inserting)
  or −0.018 (retracting) at the target size ``size0 = 0.15`` (12 mm marker
  ≈ 57 mm away), hence ``t_size = 0.06`` (±0.03), wider than either step.
  (Measured from the target with ``reset(options={"features": (0, 0, 0.15)})``
  and one step: joint6+ moves x by 0.085, joint5+ moves y by 0.089.)
* The failure box ``m_x = m_y = 1.8`` (±0.9) is the image less a 5 % border,
  where the marker begins to leave the view; ``m_size = 0.2`` (size in
  (0.05, 0.25)) keeps the marker between ≈ 6 px and ≈ 32 px at 128 px.

All widths are full widths, as in the paper.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from lapctl._validation import as_finite_vector
from lapctl.errors import ConfigurationError

__all__ = ["TaskSpec", "FEATURE_NAMES"]

FEATURE_NAMES: tuple[str, str, str] = ("x", "y", "size")


def _vec(values: ArrayLike, name: str) -> np.ndarray:
    arr = as_finite_vector(values, 3, name)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class TaskSpec:
    """Target, tolerance (``t_i``), failure (``m_i``) boxes and reward weights (``λ_i``).

    Args:
        target: ``(x0, y0, size0)``.
        tolerance: Full widths ``t_i`` of the success box.
        max_error: Full widths ``m_i`` of the failure box (each > ``t_i``).
        weights: ``λ_i`` of the shaped reward; the step reward lies in
            ``[-Σλ_i, 0]``.

    Example:
        >>> spec = TaskSpec()
        >>> spec.in_tolerance([0.05, -0.09, 0.16])
        True
        >>> spec.out_of_bounds([0.95, 0.0, 0.15])
        True
    """

    target: np.ndarray = field(default_factory=lambda: _vec((0.0, 0.0, 0.15), "target"))
    tolerance: np.ndarray = field(default_factory=lambda: _vec((0.2, 0.2, 0.06), "tolerance"))
    max_error: np.ndarray = field(default_factory=lambda: _vec((1.8, 1.8, 0.2), "max_error"))
    weights: np.ndarray = field(default_factory=lambda: _vec((1 / 3, 1 / 3, 1 / 3), "weights"))

    def __post_init__(self) -> None:
        for name in ("target", "tolerance", "max_error", "weights"):
            object.__setattr__(self, name, _vec(getattr(self, name), name))
        if np.any(self.tolerance <= 0):
            raise ConfigurationError(f"tolerance widths must be > 0, got {self.tolerance.tolist()}")
        if np.any(self.max_error <= self.tolerance):
            raise ConfigurationError(
                "each max_error width must exceed its tolerance width, got "
                f"max_error={self.max_error.tolist()} tolerance={self.tolerance.tolist()}"
            )
        if np.any(self.weights < 0):
            raise ConfigurationError(f"weights must be >= 0, got {self.weights.tolist()}")
        if not 0 < self.target[2] - self.max_error[2] / 2:
            raise ConfigurationError("the failure box on size must stay above size 0")

    def error(self, features: ArrayLike) -> np.ndarray:
        """``|i - i0|`` for each feature."""
        return np.abs(np.asarray(features, dtype=float) - self.target)

    def in_tolerance(self, features: ArrayLike) -> bool:
        """Every ``|i - i0| <= t_i / 2``."""
        return bool(np.all(self.error(features) <= self.tolerance / 2))

    def out_of_bounds(self, features: ArrayLike) -> bool:
        """Any ``|i - i0| > m_i / 2`` (non-finite features count as out of bounds)."""
        f = np.asarray(features, dtype=float)
        if not np.all(np.isfinite(f)):
            return True
        return bool(np.any(self.error(f) > self.max_error / 2))
