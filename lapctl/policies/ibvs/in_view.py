r"""The pair's secondary task with a focus: keep the other instrument in view where possible.

With ``focus="left"`` or ``"right"`` the pair's IBVS-QP servoes the focused
instrument's ``(x, y, log size)`` to the paper's target, which, on the arm's
three free joints (pan, tilt, insertion), fixes the step: the primary task has
no null space to put a secondary task in. The other instrument's view is
therefore a soft term of the same QP, active only while its marker is outside
a band of the image, :math:`|x| \le b`, :math:`|y| \le b`: for each component
beyond it the objective gains

.. math::

    w \, \big(L_i J\,\Delta q + k\,(s_i - \mathrm{clip}(s_i, -b, b))\big)^2,

with :math:`L_i` the marker's point row (:class:`~lapctl.policies.ibvs.interaction.FeatureInteraction`)
and :math:`w < 1` its weight against the primary's unit weights. Inside the band
the term is absent and the law is exactly the focused instrument's; beyond it
the term trades a small error of the focused instrument (of the order of
:math:`w` times the other's overshoot) for bringing the other back towards the
band. The band's default, 0.8, is inside the tracking task's failure box (±0.9).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from lapctl._validation import finite
from lapctl.errors import ConfigurationError

__all__ = ["InViewTerm", "DEFAULT_IN_VIEW_BAND", "DEFAULT_IN_VIEW_WEIGHT"]

#: Half-width of the image band (normalised units) the other instrument is kept inside.
DEFAULT_IN_VIEW_BAND = 0.8
#: Weight of each active in-view row against the primary task's unit weights.
DEFAULT_IN_VIEW_WEIGHT = 0.5


class InViewTerm:
    """The soft in-view rows of the module docstring for one marker.

    Args:
        band: :math:`b`, in (0, 1].
        weight: :math:`w`, > 0.

    Example:
        >>> term = InViewTerm()
        >>> L = np.arange(18.0).reshape(3, 6)            # a marker's (x, y, log size) rows
        >>> term.rows(L, [0.5, -0.2]) is None             # inside the band: no term
        True
        >>> rows, err = term.rows(L, [0.9, -0.2])         # x beyond it by 0.1
        >>> rows.shape, err.round(4).tolist()
        ((1, 6), [0.0707])
    """

    def __init__(
        self, band: float = DEFAULT_IN_VIEW_BAND, weight: float = DEFAULT_IN_VIEW_WEIGHT
    ) -> None:
        b = finite(band, "in_view_band", 0.0, strict=True)
        if not b <= 1.0:
            raise ConfigurationError(f"in_view_band must be in (0, 1], got {band!r}")
        self.band = b
        self.weight = finite(weight, "in_view_weight", 0.0, strict=True)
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
