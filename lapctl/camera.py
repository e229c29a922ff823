"""Camera intrinsics, projection and the image-feature conversions (no Pinocchio import).

:class:`CameraIntrinsics` converts pixels to the normalised image features that
:mod:`lapctl.task` defines, and back. This module needs only numpy, so the vision
pipeline can use it without the kinematics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from lapctl._validation import is_number
from lapctl.errors import ConfigurationError

__all__ = ["CameraIntrinsics", "DEFAULT_FOV_Y_DEG", "polygon_ellipse"]

#: Vertical field of view of the simulated 0° laparoscope (typical scopes: 70–80° diagonal).
DEFAULT_FOV_Y_DEG = 70.0


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole camera with square pixels and the principal point at the centre.

    Args:
        width: Image width (px).
        height: Image height (px).
        fov_y_deg: Vertical field of view (degrees), as PyBullet's projection takes it.
        near_m: Near clipping distance for rendering.
        far_m: Far clipping distance for rendering.

    Example:
        >>> cam = CameraIntrinsics(128, 128)
        >>> round(cam.fy, 2)
        91.4
        >>> cam.project([[0.0, 0.0, 0.1]]).tolist()
        [[63.5, 63.5]]
    """

    width: int = 128
    height: int = 128
    fov_y_deg: float = DEFAULT_FOV_Y_DEG
    near_m: float = 0.002
    far_m: float = 1.0

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 8 <= v <= 4096:
                raise ConfigurationError(f"{name} must be an integer in [8, 4096], got {v!r}")
        for name in ("fov_y_deg", "near_m", "far_m"):
            v = getattr(self, name)
            if not is_number(v):
                raise ConfigurationError(f"{name} must be a number, got {v!r}")
        if not (np.isfinite(self.fov_y_deg) and 1.0 <= self.fov_y_deg <= 170.0):
            raise ConfigurationError(f"fov_y_deg must be in [1, 170], got {self.fov_y_deg!r}")
        if not (0 < self.near_m < self.far_m < math.inf):
            raise ConfigurationError(f"need 0 < near_m < far_m, got {self.near_m}, {self.far_m}")

    @property
    def fy(self) -> float:
        """Focal length in pixels (vertical = horizontal: square pixels)."""
        return (self.height / 2.0) / math.tan(math.radians(self.fov_y_deg) / 2.0)

    @property
    def fx(self) -> float:
        """Horizontal focal length in pixels (equals ``fy``)."""
        return self.fy

    @property
    def cx(self) -> float:
        """Principal point, x (px)."""
        return (self.width - 1) / 2.0

    @property
    def cy(self) -> float:
        """Principal point, y (px)."""
        return (self.height - 1) / 2.0

    def project(self, points_camera: ArrayLike) -> np.ndarray:
        """Project (N, 3) points in the optical frame (z forward) to (N, 2) pixels."""
        p = np.atleast_2d(_float_array(points_camera, "points"))
        if p.ndim != 2 or p.shape[1] != 3:
            raise ConfigurationError(f"points must have shape (N, 3), got {p.shape}")
        if not np.isfinite(p).all():
            raise ConfigurationError("points must be finite (no NaN or infinity)")
        z = p[:, 2]
        if np.any(z <= 0):
            raise ConfigurationError("cannot project points at or behind the camera (z <= 0)")
        return np.stack([self.fx * p[:, 0] / z + self.cx, self.fy * p[:, 1] / z + self.cy], axis=1)

    def pixels_to_features(self, uv: ArrayLike) -> np.ndarray:
        """Pixel coordinates (..., 2) to normalised features x, y in [-1, 1]."""
        a = _pairs(uv, "pixel coordinates")
        return np.stack(
            [
                (a[..., 0] - self.cx) / (self.width / 2.0),
                (a[..., 1] - self.cy) / (self.height / 2.0),
            ],
            axis=-1,
        )

    def features_to_pixels(self, xy: ArrayLike) -> np.ndarray:
        """Normalised features (..., 2) to pixel coordinates."""
        a = _pairs(xy, "features")
        return np.stack(
            [a[..., 0] * self.width / 2.0 + self.cx, a[..., 1] * self.height / 2.0 + self.cy],
            axis=-1,
        )

    def feature_to_metric_scale(self) -> tuple[float, float]:
        """Factors that turn feature x, y into metric normalised coordinates X/Z, Y/Z."""
        return (self.width / 2.0) / self.fx, (self.height / 2.0) / self.fy

    def scaled(self, width: int, height: int) -> CameraIntrinsics:
        """The same lens at another resolution."""
        return CameraIntrinsics(width, height, self.fov_y_deg, self.near_m, self.far_m)


def _float_array(value: ArrayLike, name: str) -> np.ndarray:
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ConfigurationError(f"{name} must be numbers, got {value!r:.60}") from exc


def _pairs(value: ArrayLike, name: str) -> np.ndarray:
    """``value`` as floats whose last axis holds (x, y) pairs (ConfigurationError else)."""
    a = _float_array(value, name)
    if a.ndim == 0 or a.shape[-1] != 2:
        raise ConfigurationError(f"{name} must have shape (..., 2), got {a.shape}")
    return a


def polygon_ellipse(uv: np.ndarray) -> tuple[np.ndarray, float, float, float]:
    """Centroid, full major and minor axes, and area of a polygon's moment ellipse.

    The moments are those of the filled polygon (exact, from its vertices
    ``uv``, ``(N, 2)`` pixels in order); the full axes are
    ``4 sqrt(eigenvalue)`` of the second central moments over the area, exact
    for an ellipse. The ground truth of a projected marker disc and the
    marker-less tracker's marker estimate both use it.

    >>> t = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    >>> c, major, minor, area = polygon_ellipse(np.c_[10 + 8 * np.cos(t), 5 + 3 * np.sin(t)])
    >>> [round(float(v), 2) for v in (*c, major, minor)]
    [10.0, 5.0, 16.0, 6.0]
    """
    x, y = uv[:, 0], uv[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    area = cross.sum() / 2.0
    if abs(area) < 1e-12:
        c = uv.mean(axis=0)
        return c, 0.0, 0.0, 0.0
    cx = ((x + xn) * cross).sum() / (6 * area)
    cy = ((y + yn) * cross).sum() / (6 * area)
    sxx = ((x * x + x * xn + xn * xn) * cross).sum() / (12 * area) - cx * cx
    syy = ((y * y + y * yn + yn * yn) * cross).sum() / (12 * area) - cy * cy
    sxy = ((x * yn + 2 * x * y + 2 * xn * yn + xn * y) * cross).sum() / (24 * area) - cx * cy
    evals = np.linalg.eigvalsh(np.array([[sxx, sxy], [sxy, syy]]))
    evals = np.clip(evals, 0.0, None)
    return np.array([cx, cy]), float(4 * np.sqrt(evals[1])), float(4 * np.sqrt(evals[0])), abs(area)
