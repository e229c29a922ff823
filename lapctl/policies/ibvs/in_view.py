r"""The pair's secondary task with a focus: keep the other instrument in view where possible.

With ``focus="left"`` or ``"right"`` the pair's IBVS-QP servoes the focused
instrument's ``(x, y, log size)`` to the paper's target, which, on the arm's
three free joints (pan, tilt, insertion), fixes the step: the primary task has
no null space to put a secondary task in. What it has is its tolerance box:
anywhere in it the focused instrument is served. So the other instrument's
view is a soft term of the same QP that acts only there:

* only while the other's marker is outside a band of the image,
  :math:`|x| \le b`, :math:`|y| \le b`: for each component beyond it the
  objective gains :math:`w\,\big(L_i J\,\Delta q + k\,(s_i - \mathrm{clip}(s_i,
  -b, b))\big)^2`, with :math:`L_i` the marker's point row
  (:class:`~lapctl.policies.ibvs.interaction.FeatureInteraction`);
* only while the focused instrument is inside its tolerance box shrunk by
  ``keep_margin``, and then with hard rows that keep its linearised next
  features inside that box
  (:class:`~lapctl.policies.ibvs.controller.SecondaryTask`'s bounds).

Outside the box the law is the focused instrument's alone, so it reaches its
tolerance as the one-instrument law does; inside it, the other is brought
towards the band as far as the box allows. The band's default, 0.8, is inside
the tracking task's failure box (±0.9).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from lapctl._validation import finite
from lapctl.errors import ConfigurationError
from lapctl.policies.ibvs.controller import SecondaryTask

__all__ = [
    "InViewTerm",
    "DEFAULT_IN_VIEW_BAND",
    "DEFAULT_IN_VIEW_WEIGHT",
    "DEFAULT_KEEP_MARGIN",
]

#: Half-width of the image band (normalised units) the other instrument is kept inside.
DEFAULT_IN_VIEW_BAND = 0.8
#: Weight of each active in-view row against the primary task's unit weights.
DEFAULT_IN_VIEW_WEIGHT = 1.0
#: Share of the focused instrument's tolerance half-widths the in-view term may use.
DEFAULT_KEEP_MARGIN = 0.8


class InViewTerm:
    """The in-view secondary task of the module docstring for one marker.

    Args:
        band: :math:`b`, in (0, 1].
        weight: :math:`w`, > 0.
        keep_margin: Share of the focused instrument's tolerance half-widths
            the term may take it to, in (0, 1].

    Example:
        >>> term = InViewTerm()
        >>> L = np.arange(18.0).reshape(3, 6)            # the other's (x, y, log size) rows
        >>> term.rows(L, [0.5, -0.2]) is None             # inside the band: no term
        True
        >>> rows, err = term.rows(L, [0.9, -0.2])         # x beyond it by 0.1
        >>> rows.shape, err.round(4).tolist()
        ((1, 6), [0.1])
        >>> box = ([0.2, 0.2, 0.06], 0.15)                # the paper's tolerance, size target
        >>> term.task(L, [0.9, -0.2], [0.05, 0.0, 0.0], *box).keep_upper.round(3).tolist()
        [0.08, 0.08, 0.148]
        >>> term.task(L, [0.9, -0.2], [0.09, 0.0, 0.0], *box) is None   # focused near its border
        True
    """

    def __init__(
        self,
        band: float = DEFAULT_IN_VIEW_BAND,
        weight: float = DEFAULT_IN_VIEW_WEIGHT,
        keep_margin: float = DEFAULT_KEEP_MARGIN,
    ) -> None:
        b = finite(band, "in_view_band", 0.0, strict=True)
        if not b <= 1.0:
            raise ConfigurationError(f"in_view_band must be in (0, 1], got {band!r}")
        self.band = b
        self.weight = finite(weight, "in_view_weight", 0.0, strict=True)
        m = finite(keep_margin, "keep_margin", 0.0, strict=True)
        if not m <= 1.0:
            raise ConfigurationError(f"keep_margin must be in (0, 1], got {keep_margin!r}")
        self.keep_margin = m
        self._sqrt_w = float(np.sqrt(self.weight))

    def rows(self, matrix: ArrayLike, xy: ArrayLike) -> tuple[np.ndarray, np.ndarray] | None:
        """The active rows ``(sqrt(w) L_i, sqrt(w) overshoot_i)``, or ``None`` inside the band.

        Args:
            matrix: The marker's interaction matrix (3, 6), rows ``(x, y, log size)``.
            xy: The marker's ``(x, y)`` now.
        """
        p = np.asarray(xy, dtype=float)[:2]
        over = p - np.clip(p, -self.band, self.band)
        active = np.flatnonzero(over != 0.0)
        if active.size == 0:
            return None
        L = np.asarray(matrix, dtype=float)[active]
        return self._sqrt_w * L, self._sqrt_w * over[active]

    def task(
        self,
        matrix: ArrayLike,
        xy: ArrayLike,
        primary_error: ArrayLike,
        tolerance: ArrayLike,
        size_target: float,
    ) -> SecondaryTask | None:
        """The secondary task of this step, or ``None`` (the other in the band, or the focused outside its box).

        Args:
            matrix: The other marker's interaction matrix (3, 6).
            xy: The other marker's ``(x, y)``.
            primary_error: The focused instrument's ``(x, y, log size)`` error now.
            tolerance: Its tolerance box's full widths ``(t_x, t_y, t_size)``.
            size_target: Its target size (> ``t_size / 2``).
        """
        t = self.keep_margin * np.asarray(tolerance, dtype=float) / 2.0
        s0 = float(size_target)
        if not s0 > t[2]:  # checked at every step, whether the term acts or not
            raise ConfigurationError(
                f"the size target {s0} must exceed the kept size half-width {t[2]}"
            )
        rows = self.rows(matrix, xy)
        if rows is None:
            return None
        e = np.asarray(primary_error, dtype=float)
        lower = np.array([-t[0], -t[1], math.log((s0 - t[2]) / s0)])
        upper = np.array([t[0], t[1], math.log((s0 + t[2]) / s0)])
        if np.any(e < lower) or np.any(e > upper):
            return None  # the primary first: it reaches its box alone
        return SecondaryTask(rows[0], rows[1], lower, upper)
