r"""Interaction matrix of the image features ``s = (x, y, log size)`` of a circular marker.

The classical point interaction matrix (Chaumette & Hutchinson 2006) for ``x`` and
``y``, and for ``log size`` the row of the disc's depth, :math:`-\dot Z / Z`; the
depth is never fixed but estimated from the apparent size,
:math:`\hat Z = f_x D / (W\,\mathrm{size})`. The docs page "IBVS as a quadratic
program" derives the matrix.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from lapctl._validation import as_finite_vector, positive
from lapctl.camera import CameraIntrinsics
from lapctl.errors import ConfigurationError
from lapctl.sim.instrument import MARKER_DIAMETER_M

__all__ = ["FeatureInteraction"]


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
