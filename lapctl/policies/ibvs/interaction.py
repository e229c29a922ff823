r"""Interaction matrices: of one marker's ``s = (x, y, log size)``, and of a pair's features.

The classical point interaction matrix (Chaumette & Hutchinson 2006) for ``x`` and
``y``, and for ``log size`` the row of the disc's depth, :math:`-\dot Z / Z`; the
depth is never fixed but estimated from the apparent size,
:math:`\hat Z = f_x D / (W\,\mathrm{size})`. The docs page "IBVS as a quadratic
program" derives the matrix.

Two instruments (:class:`PairInteraction`): the pair's features are the
midpoint :math:`m = (p_l + p_r)/2` of the two markers' ``(x, y)`` and the spread
:math:`\sigma = \lVert p_l - p_r \rVert / 2` (the convention of
:func:`lapctl.task.pair_features`). With :math:`L_l, L_r` the two markers' point
rows (each at its own depth, from its own size),

.. math::

    L_m = \tfrac12 (L_l + L_r), \qquad
    L_\sigma = \frac{(p_l - p_r)^\top (L_l - L_r)}{4\sigma}, \qquad
    L_{\log\sigma} = L_\sigma / \sigma ,

the last by the chain rule on :math:`\sigma = \lVert d \rVert / 2`,
:math:`\dot\sigma = d^\top \dot d / (2 \lVert d \rVert)`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from lapctl._validation import as_finite_vector, positive
from lapctl.camera import CameraIntrinsics
from lapctl.errors import ConfigurationError
from lapctl.sim.instrument import MARKER_DIAMETER_M
from lapctl.task import pair_features

__all__ = ["FeatureInteraction", "PairInteraction", "MIN_SPREAD"]

#: Smallest spread the pair's log-spread row is computed at (markers closer than this overlap).
MIN_SPREAD = 1e-3


class FeatureInteraction:
    """Interaction matrix ``L`` (3×6) of ``s = (x, y, log size)`` for a disc marker.

    Args:
        intrinsics: The camera; only its aspect and field of view matter, since the
            features are normalised. ``CameraIntrinsics(128, 128)`` by default.
        marker_diameter_m: Diameter of the circular marker (m).

    Example:
        >>> fi = FeatureInteraction()
        >>> round(fi.depth_m(0.15), 4)      # size 0.15 <=> about 57 mm away
        0.0571
        >>> L = fi.matrix([0.0, 0.0, 0.15])
        >>> L.shape, round(float(L[2, 2]), 1)      # d(log size)/dv_z = 1/Z
        ((3, 6), 17.5)
    """

    def __init__(
        self,
        intrinsics: CameraIntrinsics | None = None,
        marker_diameter_m: float = MARKER_DIAMETER_M,
    ) -> None:
        cam = intrinsics if intrinsics is not None else CameraIntrinsics(128, 128)
        if not isinstance(cam, CameraIntrinsics):
            raise ConfigurationError(f"intrinsics must be a CameraIntrinsics, got {cam!r}")
        self.intrinsics = cam
        self.marker_diameter_m = positive(marker_diameter_m, "marker_diameter_m")
        self._kx, self._ky = cam.feature_to_metric_scale()
        # size = f_x D / (W Z)  =>  Z = depth_factor / size
        self._depth_factor = cam.fx * self.marker_diameter_m / cam.width
        self._L = np.zeros((3, 6))

    def depth_m(self, size: float) -> float:
        """Depth ``Z`` (m) of the marker estimated from its apparent ``size`` (> 0)."""
        if not size > 0.0:
            raise ConfigurationError(f"feature size must be > 0 to estimate the depth, got {size}")
        return self._depth_factor / size

    def matrix(self, features: ArrayLike) -> np.ndarray:
        """Return ``L`` (3, 6), rows ``d(x, y, log size)/d[v; ω]`` (camera frame), a new array."""
        f = as_finite_vector(features, 3, "features")
        return self.matrix_unchecked(f[0], f[1], f[2]).copy()

    def matrix_unchecked(self, x: float, y: float, size: float) -> np.ndarray:
        """Hot-path :meth:`matrix`: fills and returns an internal buffer (do not keep it)."""
        kx, ky = self._kx, self._ky
        xm, ym = kx * x, ky * y
        inv_z = 1.0 / self.depth_m(size)
        L = self._L
        # x = xm / kx, y = ym / ky: divide the metric rows by the scale factors.
        L[0, 0] = -inv_z / kx
        L[0, 2] = xm * inv_z / kx
        L[0, 3] = xm * ym / kx
        L[0, 4] = -(1.0 + xm * xm) / kx
        L[0, 5] = ym / kx
        L[1, 1] = -inv_z / ky
        L[1, 2] = ym * inv_z / ky
        L[1, 3] = (1.0 + ym * ym) / ky
        L[1, 4] = -xm * ym / ky
        L[1, 5] = -xm / ky
        L[2, 2] = inv_z
        L[2, 3] = ym
        L[2, 4] = -xm
        return L


class PairInteraction:
    r"""Interaction matrix (3×6) of a pair's ``(m_x, m_y, spread)`` or ``(m_x, m_y, log spread)``.

    The rows of the module docstring, from each marker's ``(x, y, size)``: its
    point rows and its depth (estimated from its size, as
    :class:`FeatureInteraction` does).

    For :class:`~lapctl.policies.ibvs.controller.IBVSController`, which asks its
    ``interaction`` for ``matrix_unchecked(x, y, size)`` of the features it is
    given and servoes ``(x, y, log size)``, :meth:`bind` stores this step's two
    markers: ``matrix(f)`` and ``matrix_unchecked(m_x, m_y, spread)`` then
    return the ``(m_x, m_y, log spread)`` matrix of the bound pair (and refuse
    features that are not the bound pair's); :meth:`bind_one` binds one marker
    instead.

    Args:
        intrinsics: The camera (``CameraIntrinsics(128, 128)`` by default).
        marker_diameter_m: Diameter of each circular marker (m).

    Example:
        >>> pi = PairInteraction()
        >>> L = pi.pair_matrix([-0.5, 0.0, 0.15], [0.5, 0.0, 0.15])  # spread 0.5, 57 mm away
        >>> L.shape, round(float(L[2, 2]), 2)    # spread grows as the scope moves in
        ((3, 6), 8.75)
        >>> bool(np.allclose(L[:2], 0.5 * (pi.point.matrix([-0.5, 0, 0.15])[:2]
        ...                                + pi.point.matrix([0.5, 0, 0.15])[:2])))
        True
    """

    def __init__(
        self,
        intrinsics: CameraIntrinsics | None = None,
        marker_diameter_m: float = MARKER_DIAMETER_M,
    ) -> None:
        self.point = FeatureInteraction(intrinsics, marker_diameter_m)
        self.intrinsics = self.point.intrinsics
        self.marker_diameter_m = self.point.marker_diameter_m
        self._bound: tuple[np.ndarray, np.ndarray] | None = None
        self._L = np.zeros((3, 6))

    @staticmethod
    def features(left: ArrayLike, right: ArrayLike) -> np.ndarray:
        """The pair's ``(m_x, m_y, spread)`` (:func:`lapctl.task.pair_features`), checked."""
        lf = as_finite_vector(left, 3, "left features")
        rf = as_finite_vector(right, 3, "right features")
        return pair_features(lf, rf)

    def _rows(self, left: ArrayLike, right: ArrayLike) -> tuple[np.ndarray, np.ndarray, float]:
        lf = as_finite_vector(left, 3, "left features")
        rf = as_finite_vector(right, 3, "right features")
        Ll = self.point.matrix(lf)[:2]
        Lr = self.point.matrix(rf)[:2]
        d = lf[:2] - rf[:2]
        spread = 0.5 * float(np.hypot(d[0], d[1]))
        mid = 0.5 * (Ll + Lr)
        if spread < MIN_SPREAD:  # coincident markers: the spread has no direction
            return mid, np.zeros(6), spread
        return mid, d @ (Ll - Lr) / (4.0 * spread), spread

    def pair_matrix(self, left: ArrayLike, right: ArrayLike) -> np.ndarray:
        """``d(m_x, m_y, spread)/d[v; ω]`` (3, 6), camera frame, a new array."""
        mid, row, _ = self._rows(left, right)
        return np.vstack([mid, row])

    def log_pair_matrix(self, left: ArrayLike, right: ArrayLike) -> np.ndarray:
        """``d(m_x, m_y, log spread)/d[v; ω]`` (3, 6); the spread is floored at :data:`MIN_SPREAD`."""
        mid, row, spread = self._rows(left, right)
        return np.vstack([mid, row / max(spread, MIN_SPREAD)])

    def bind(self, left: ArrayLike, right: ArrayLike) -> np.ndarray:
        """Store this step's two markers; returns the pair's features the controller is given.

        The spread returned is floored at :data:`MIN_SPREAD` (the controller
        takes the log of it).
        """
        self._L[:] = self.log_pair_matrix(left, right)
        f = self.features(left, right)
        f[2] = max(f[2], MIN_SPREAD)
        self._bound = (f, self._L)
        return f.copy()

    def bind_one(self, features: ArrayLike) -> np.ndarray:
        """Store one marker's ``(x, y, size)``: the controller then servoes it alone.

        :meth:`matrix_unchecked` gives that marker's ``(x, y, log size)``
        matrix (:class:`FeatureInteraction`): the pair policies' fallback while
        the other instrument is lost. Returns the features, checked.
        """
        f = as_finite_vector(features, 3, "features")
        self._L[:] = self.point.matrix(f)
        self._bound = (f, self._L)
        return f.copy()

    def matrix(self, features: ArrayLike) -> np.ndarray:
        """:meth:`matrix_unchecked` of ``features`` (the bound ones), a new array."""
        f = as_finite_vector(features, 3, "features")
        return self.matrix_unchecked(f[0], f[1], f[2]).copy()

    def matrix_unchecked(self, x: float, y: float, size: float) -> np.ndarray:
        """The bound pair's ``(m_x, m_y, log spread)`` matrix (the controller's hot path).

        Raises:
            ConfigurationError: When nothing is bound, or ``(x, y, size)`` is not
                what was bound (the pair's ``(m_x, m_y, spread)``, or the one marker's
                features).
        """
        if self._bound is None:
            raise ConfigurationError("PairInteraction: bind(left, right) the two markers first")
        f, L = self._bound
        if not np.allclose((x, y, size), f, rtol=0.0, atol=1e-12):
            raise ConfigurationError(
                f"PairInteraction is bound to the pair features {f.tolist()}, asked for "
                f"{[x, y, size]}; bind(left, right) this step's markers"
            )
        return L
