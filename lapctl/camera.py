"""Camera intrinsics, projection, lens distortion and the image-feature conversions.

:class:`CameraIntrinsics` converts pixels to the normalised image features of
:mod:`lapctl.task` and back; with a :class:`LensDistortion` it is a real endoscope's
camera, whose ``undistort_*`` methods take a tracker's measurements back to the pinhole
camera (:attr:`CameraIntrinsics.pinhole`) of the features, the ground truth and the IBVS
(``docs/concepts/optics.rst``, "The lens in the camera model"). Needs only numpy (and
OpenCV in the distortion's methods): no Pinocchio, no simulator.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from lapctl._validation import check_int, is_number
from lapctl.errors import ConfigurationError, SimulationError

__all__ = [
    "CameraIntrinsics",
    "LensDistortion",
    "DEFAULT_FOV_Y_DEG",
    "MIN_IMAGE_SIDE",
    "MAX_IMAGE_SIDE",
    "polygon_ellipse",
]

#: Vertical field of view of the simulated 0° laparoscope (typical scopes: 70–80° diagonal).
DEFAULT_FOV_Y_DEG = 70.0
#: The smallest and largest image side in pixels that a camera (and every frame lapctl writes) has.
MIN_IMAGE_SIDE, MAX_IMAGE_SIDE = 8, 4096


@dataclass(frozen=True)
class CameraIntrinsics:
    """Camera with square pixels, the principal point at the centre and an optional lens.

    Without ``lens`` it is a pinhole camera (scenarios A to C); a lens with both
    coefficients 0 is stored as ``None``, so "no distortion" has one form.

    Args:
        width: Image width (px).
        height: Image height (px).
        fov_y_deg: Vertical field of view (degrees), as PyBullet's projection takes it.
        near_m: Near clipping distance for rendering.
        far_m: Far clipping distance for rendering.
        lens: Radial distortion of the lens (:class:`LensDistortion`), or ``None``
            for none; one that folds over inside this camera's image is refused.

    Example:
        >>> cam = CameraIntrinsics(128, 128)
        >>> round(cam.fy, 2)
        91.4
        >>> cam.project([[0.0, 0.0, 0.1]]).tolist()
        [[63.5, 63.5]]
        >>> scope = CameraIntrinsics(128, 128, lens=LensDistortion(k1=-0.2, k2=0.02))
        >>> seen = scope.project([[0.05, -0.04, 0.1]])     # a point near the corner
        >>> seen.round(2).tolist(), scope.pinhole.project([[0.05, -0.04, 0.1]]).round(2).tolist()
        ([[105.61, 29.81]], [[109.2, 26.94]])
        >>> scope.undistort_pixels(seen).round(2).tolist()
        [[109.2, 26.94]]
    """

    width: int = 128
    height: int = 128
    fov_y_deg: float = DEFAULT_FOV_Y_DEG
    near_m: float = 0.002
    far_m: float = 1.0
    lens: LensDistortion | None = None

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            check_int(getattr(self, name), name, MIN_IMAGE_SIDE, MAX_IMAGE_SIDE)
        for name in ("fov_y_deg", "near_m", "far_m"):
            v = getattr(self, name)
            if not is_number(v):
                raise ConfigurationError(f"{name} must be a number, got {v!r}")
        if not (np.isfinite(self.fov_y_deg) and 1.0 <= self.fov_y_deg <= 170.0):
            raise ConfigurationError(f"fov_y_deg must be in [1, 170], got {self.fov_y_deg!r}")
        if not (0 < self.near_m < self.far_m < math.inf):
            raise ConfigurationError(f"need 0 < near_m < far_m, got {self.near_m}, {self.far_m}")
        if self.lens is not None:
            if not isinstance(self.lens, LensDistortion):
                raise ConfigurationError(
                    f"lens must be a LensDistortion or None, got {type(self.lens).__name__}"
                )
            if self.lens.is_identity:
                object.__setattr__(self, "lens", None)
            else:
                self.lens.check(self)

    @property
    def pinhole(self) -> CameraIntrinsics:
        """The same camera without its lens (itself when it has none)."""
        return self if self.lens is None else replace(self, lens=None)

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
        """Project (N, 3) points in the optical frame (z forward) to (N, 2) pixels.

        The pixels the image shows: through the lens when there is one
        (:meth:`LensDistortion.distort_points`), the pinhole projection otherwise.
        """
        p = _points(points_camera, 3)
        z = p[:, 2]
        if np.any(z <= 0):
            raise ConfigurationError("cannot project points at or behind the camera (z <= 0)")
        uv = np.stack([self.fx * p[:, 0] / z + self.cx, self.fy * p[:, 1] / z + self.cy], axis=1)
        return uv if self.lens is None else self.lens.distort_points(uv, self)

    def distort_pixels(self, uv: ArrayLike) -> np.ndarray:
        """Pinhole pixels (..., 2) to where this camera's lens shows them (a copy without a lens)."""
        return self._through_lens(uv, "distort_points")

    def undistort_pixels(self, uv: ArrayLike) -> np.ndarray:
        """Pixels (..., 2) of this camera's image to the pinhole camera's (a copy without a lens)."""
        return self._through_lens(uv, "undistort_points")

    def _through_lens(self, uv: ArrayLike, method: str) -> np.ndarray:
        a = _pairs(uv, "pixel coordinates")
        if self.lens is None:
            return a.copy()
        return getattr(self.lens, method)(a.reshape(-1, 2), self).reshape(a.shape)

    def undistort_features(self, xy: ArrayLike) -> np.ndarray:
        """Features x, y (..., 2) measured in this camera's image to the pinhole camera's.

        >>> scope = CameraIntrinsics(128, 128, lens=LensDistortion(k1=-0.2, k2=0.02))
        >>> scope.undistort_features([[0.0, 0.0], [0.6, -0.5]]).round(3).tolist()
        [[0.0, 0.0], [0.643, -0.535]]
        """
        if self.lens is None:
            return _pairs(xy, "features").copy()
        return self.pixels_to_features(self.undistort_pixels(self.features_to_pixels(xy)))

    def distort_features(self, xy: ArrayLike) -> np.ndarray:
        """Pinhole features x, y (..., 2) to where this camera's image shows them."""
        if self.lens is None:
            return _pairs(xy, "features").copy()
        return self.pixels_to_features(self.distort_pixels(self.features_to_pixels(xy)))

    def undistort_ellipse(
        self, center: ArrayLike, major: float, minor: float, angle: float
    ) -> tuple[np.ndarray, float, float, float]:
        """An ellipse measured in this camera's image (pixels) as the pinhole camera sees it.

        The moment ellipse (:func:`polygon_ellipse`) of its undistorted outline
        (64 points); without a lens, the ellipse itself.

        Args:
            center: Centre ``(u, v)`` (px).
            major: Full major axis (px, >= 0).
            minor: Full minor axis (px, >= 0).
            angle: Direction of the major axis (rad, from ``+u`` towards ``+v``).

        Returns:
            ``(center, major, minor, angle)`` in the pinhole camera's pixels.

        >>> scope = CameraIntrinsics(128, 128, lens=LensDistortion(k1=-0.2, k2=0.02))
        >>> c, major, minor, angle = scope.undistort_ellipse((110.0, 20.0), 12.0, 12.0, 0.0)
        >>> c.round(2).tolist(), round(major, 2), round(minor, 2)
        ([116.49, 13.93], 18.16, 13.61)
        """
        c = _pairs(center, "center").reshape(2)
        values = (major, minor, angle)
        if not all(is_number(v) and math.isfinite(v) for v in values) or min(major, minor) < 0:
            raise ConfigurationError(
                f"the ellipse needs finite axes >= 0 and a finite angle, got {values!r}"
            )
        if self.lens is None:
            return c.copy(), float(major), float(minor), float(angle)
        if major == 0.0:
            return self.lens.undistort_points(c[None, :], self)[0], 0.0, 0.0, float(angle)
        t = _OUTLINE
        ca, sa = math.cos(angle), math.sin(angle)
        a, b = (major / 2.0) * np.cos(t), (minor / 2.0) * np.sin(t)
        outline = np.column_stack([c[0] + a * ca - b * sa, c[1] + a * sa + b * ca])
        ideal = self.lens.undistort_points(outline, self)
        centroid, sxx, syy, sxy, area = _polygon_moments(ideal)
        if area == 0.0:  # a segment (minor 0): its ends and middle
            ends = self.lens.undistort_points(np.stack([c - major / 2 * np.array([ca, sa]),
                                                        c + major / 2 * np.array([ca, sa]), c]),
                                              self)  # fmt: skip
            d = ends[1] - ends[0]
            return ends[2], float(np.hypot(*d)), 0.0, float(math.atan2(d[1], d[0]))
        major_u, minor_u = _axes(sxx, syy, sxy)
        return (
            centroid,
            major_u * _OUTLINE_AXIS_SCALE,
            minor_u * _OUTLINE_AXIS_SCALE,
            float(0.5 * math.atan2(2.0 * sxy, sxx - syy)),
        )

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
        """The same lens (field of view and distortion) at another resolution."""
        return replace(self, width=width, height=height)


def _pairs(value: ArrayLike, name: str) -> np.ndarray:
    """``value`` as floats whose last axis holds (x, y) pairs (ConfigurationError else)."""
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ConfigurationError(f"{name} must be numbers, got {value!r:.60}") from exc
    if a.ndim == 0 or a.shape[-1] != 2:
        raise ConfigurationError(f"{name} must have shape (..., 2), got {a.shape}")
    return a


@dataclass(frozen=True)
class LensDistortion:
    """Radial lens distortion, OpenCV's model with ``k1`` and ``k2`` (no tangential terms).

    An ideal (pinhole) point at normalised coordinates :math:`(x, y)`, radius
    :math:`r`, is seen at :math:`(x, y)(1 + k_1 r^2 + k_2 r^4)`; :math:`k_1 < 0`
    is barrel distortion. The same coefficients map points and images; the
    methods take the camera whose focal length and principal point they refer to.

    Args:
        k1: Second-order radial coefficient, in [-0.5, 0.5] (endoscopes: about
            -0.3 to 0).
        k2: Fourth-order radial coefficient, in [-0.5, 0.5].

    Example:
        >>> lens = LensDistortion(k1=-0.2)
        >>> cam = CameraIntrinsics(128, 128)
        >>> seen = lens.distort_points([[120.0, 10.0]], cam)
        >>> seen.round(2).tolist(), lens.undistort_points(seen, cam).round(3).tolist()
        ([[111.81, 17.75]], [[120.0, 10.0]])
    """

    k1: float = 0.0
    k2: float = 0.0

    def __post_init__(self) -> None:
        for name in ("k1", "k2"):
            v = getattr(self, name)
            if not (is_number(v) and math.isfinite(v) and -0.5 <= v <= 0.5):
                raise ConfigurationError(f"{name} must be a number in [-0.5, 0.5], got {v!r}")
            object.__setattr__(self, name, float(v))

    @property
    def is_identity(self) -> bool:
        """Whether both coefficients are 0 (no distortion)."""
        return self.k1 == 0.0 and self.k2 == 0.0

    @property
    def fold_radius(self) -> float:
        """Normalised radius where the distorted radius stops growing (``inf``: never).

        The smallest :math:`r > 0` with :math:`1 + 3k_1r^2 + 5k_2r^4 = 0`.
        """
        return _fold_radius(self.k1, self.k2)

    def _opencv(self, cam: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
        K = np.array([[cam.fx, 0.0, cam.cx], [0.0, cam.fy, cam.cy], [0.0, 0.0, 1.0]])
        return K, np.array([self.k1, self.k2, 0.0, 0.0])

    def check(self, cam: CameraIntrinsics) -> None:
        """Raise unless the distortion is one-to-one over the whole image of ``cam``.

        Strong barrel distortion folds over: beyond some radius a larger ideal
        radius is seen at a smaller one, and the image's corners then show no
        point of the scene at all. Both are refused.

        Raises:
            ConfigurationError: When the distorted radius stops growing before it
                reaches the image's corner.
        """
        corner = math.hypot(cam.cx / cam.fx, cam.cy / cam.fy)
        r_fold = self.fold_radius
        if r_fold == math.inf:
            return
        reach = r_fold * (1 + self.k1 * r_fold**2 + self.k2 * r_fold**4)
        if reach < corner:
            raise ConfigurationError(
                f"lens distortion k1={self.k1:g}, k2={self.k2:g} folds over inside the "
                f"image of a {cam.width}x{cam.height} camera with a {cam.fov_y_deg:g} degree "
                "field of view (its corners would show nothing); use a smaller |k1| or |k2|"
            )

    def check_inverse(self, cam: CameraIntrinsics, samples: int | None = None) -> None:
        """Raise unless the image of ``cam`` undistorts and comes back to within 1e-3 px.

        OpenCV's iterative inverse stops converging at wide fields of view well
        before the distortion folds over (:meth:`check`). Every pixel is checked
        by building the maps :meth:`warp` uses (kept, so a later warp does not
        build them again); ``samples`` checks a ``samples`` x ``samples`` grid of
        pixels, edges included, instead (cheaper, and a miss between its points
        is caught when :meth:`warp` builds its maps).

        Raises:
            ConfigurationError: When the round trip misses.
        """
        if self.is_identity:
            return
        pinhole = cam.pinhole
        if samples is None:
            try:
                _distortion_maps(self, pinhole)
                return
            except SimulationError as exc:
                miss = str(exc)
        else:
            n = check_int(samples, "samples", 2)
            u, v = np.meshgrid(np.linspace(0, cam.width - 1, n), np.linspace(0, cam.height - 1, n))
            grid = np.column_stack([u.ravel(), v.ravel()])
            back = self.distort_points(self.undistort_points(grid, pinhole), pinhole)
            err = float(np.abs(back - grid).max())
            if err < 1e-3:
                return
            miss = f"a round trip misses by {err:.3g} px"
        raise ConfigurationError(
            f"lens distortion k1={self.k1:g}, k2={self.k2:g} cannot be inverted over the "
            f"image of a {cam.width}x{cam.height} camera with a {cam.fov_y_deg:g} degree "
            f"field of view ({miss}); use a smaller field of view or a smaller |k1| or |k2|"
        )

    def distort_points(self, uv: ArrayLike, cam: CameraIntrinsics) -> np.ndarray:
        """Pinhole pixels (N, 2) to where the distorted lens shows them (``cv2.projectPoints``).

        Beyond :attr:`fold_radius` (outside the image) points move out along their
        ray in proportion to their radius, so that none outside the view lands inside it.
        """
        pts = _points(uv)
        if self.is_identity or not len(pts):
            return pts
        import cv2

        K, D = self._opencv(cam)
        xy = np.column_stack([(pts[:, 0] - cam.cx) / cam.fx, (pts[:, 1] - cam.cy) / cam.fy])
        obj = np.column_stack([xy, np.ones(len(xy))])
        out, _ = cv2.projectPoints(obj, np.zeros(3), np.zeros(3), K, D)
        out = out.reshape(-1, 2)
        r = np.hypot(xy[:, 0], xy[:, 1])
        r_fold = self.fold_radius
        beyond = r > r_fold
        if beyond.any():
            scale = 1 + self.k1 * r_fold**2 + self.k2 * r_fold**4
            out[beyond, 0] = xy[beyond, 0] * scale * cam.fx + cam.cx
            out[beyond, 1] = xy[beyond, 1] * scale * cam.fy + cam.cy
        return out

    def undistort_points(self, uv: ArrayLike, cam: CameraIntrinsics) -> np.ndarray:
        """Distorted pixels (N, 2) back to pinhole pixels (``cv2.undistortPoints``, iterated).

        OpenCV's iteration runs until it moves less than 1e-10 (normalised
        units) or 100 times, not its default 5, so that a round trip through
        :meth:`distort_points` is exact to far below a pixel.
        """
        pts = _points(uv)
        if self.is_identity or not len(pts):
            return pts
        import cv2

        K, D = self._opencv(cam)
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-10)
        out = cv2.undistortPoints(pts.reshape(-1, 1, 2), K, D, P=K, criteria=criteria)
        return out.reshape(-1, 2).astype(np.float64)

    def warp(
        self,
        image: np.ndarray,
        cam: CameraIntrinsics,
        interpolation: Literal["linear", "nearest"] = "linear",
    ) -> np.ndarray:
        """The pinhole ``image`` (H, W[, C]) as the distorted lens shows it (``cv2.remap``).

        Each output pixel samples the pinhole image where :meth:`undistort_points`
        puts it; output pixels whose ray falls outside the rendered view are 0.
        Pass ``interpolation="nearest"`` for masks and label images.
        """
        if interpolation not in ("linear", "nearest"):
            raise ConfigurationError(
                f"interpolation must be 'linear' or 'nearest', got {interpolation!r}"
            )
        if not isinstance(image, np.ndarray) or image.shape[:2] != (cam.height, cam.width):
            raise ConfigurationError(
                f"image must have the camera's shape {(cam.height, cam.width)}, "
                f"got {getattr(image, 'shape', type(image).__name__)}"
            )
        if self.is_identity:
            return image.copy()
        import cv2

        map1, map2 = _distortion_maps(self, cam.pinhole)
        flag = cv2.INTER_LINEAR if interpolation == "linear" else cv2.INTER_NEAREST
        return cv2.remap(image, map1, map2, flag, borderMode=cv2.BORDER_CONSTANT)


@functools.lru_cache(maxsize=64)
def _fold_radius(k1: float, k2: float) -> float:
    """Smallest r > 0 where d/dr [r (1 + k1 r² + k2 r⁴)] = 1 + 3 k1 r² + 5 k2 r⁴ is 0 (or inf)."""
    if k2 == 0.0:
        return math.sqrt(-1.0 / (3.0 * k1)) if k1 < 0 else math.inf
    roots = np.roots([5.0 * k2, 3.0 * k1, 1.0])  # in t = r²
    t = [float(z.real) for z in roots if abs(z.imag) < 1e-12 and z.real > 0]
    return math.sqrt(min(t)) if t else math.inf


def _points(uv: ArrayLike, n: int = 2) -> np.ndarray:
    """``uv`` as a finite float64 (N, n) array (ConfigurationError else)."""
    try:
        pts = np.array(uv, dtype=np.float64, ndmin=2)
    except (TypeError, ValueError) as exc:
        raise ConfigurationError(f"points must be numbers, got {uv!r:.60}") from exc
    if pts.ndim != 2 or pts.shape[1] != n:
        raise ConfigurationError(f"points must have shape (N, {n}), got {pts.shape}")
    if not np.isfinite(pts).all():
        raise ConfigurationError("points must be finite (no NaN or infinity)")
    return pts


@functools.lru_cache(maxsize=16)
def _distortion_maps(lens: LensDistortion, cam: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """``cv2.remap`` maps (fixed point) from each distorted pixel to its pinhole location.

    ``cv2.initUndistortRectifyMap`` computes the opposite direction (the
    distorted location of each pinhole pixel), so the map is built from
    :meth:`LensDistortion.undistort_points` over the pixel grid and checked by
    mapping it forward again.
    """
    import cv2

    lens.check(cam)
    u, v = np.meshgrid(np.arange(cam.width, dtype=np.float64), np.arange(cam.height))
    grid = np.column_stack([u.ravel(), v.ravel()])
    ideal = lens.undistort_points(grid, cam)
    back = lens.distort_points(ideal, cam)
    err = float(np.abs(back - grid).max())
    if not err < 1e-3:
        raise SimulationError(
            f"undistorting the pixel grid did not converge (round-trip error {err:.3g} px)"
        )
    mx = ideal[:, 0].reshape(cam.height, cam.width).astype(np.float32)
    my = ideal[:, 1].reshape(cam.height, cam.width).astype(np.float32)
    return cv2.convertMaps(mx, my, cv2.CV_16SC2)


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
    c, sxx, syy, sxy, area = _polygon_moments(uv)
    if area == 0.0:
        return c, 0.0, 0.0, 0.0
    major, minor = _axes(sxx, syy, sxy)
    return c, major, minor, area


#: Parameters of the outline points :meth:`CameraIntrinsics.undistort_ellipse` maps.
_OUTLINE = np.linspace(0.0, 2.0 * np.pi, 64, endpoint=False)
#: The axes of a polygon of N points equally spaced in parameter on an ellipse are
#: those of the ellipse times sqrt((2 + cos(2 pi / N)) / 3) (a regular N-gon's
#: second moment over its area is R² (2 + cos(2 pi / N)) / 6, a circle's R² / 2;
#: an affine map keeps the ratio); this undoes it.
_OUTLINE_AXIS_SCALE = 1.0 / math.sqrt((2.0 + math.cos(2.0 * math.pi / len(_OUTLINE))) / 3.0)


def _polygon_moments(uv: np.ndarray) -> tuple[np.ndarray, float, float, float, float]:
    """Centroid, second central moments over the area (xx, yy, xy) and |area| of a polygon.

    A degenerate polygon (area under 1e-12) gives its vertices' mean and zeros.
    """
    x, y = uv[:, 0], uv[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    area = cross.sum() / 2.0
    if abs(area) < 1e-12:
        return uv.mean(axis=0), 0.0, 0.0, 0.0, 0.0
    cx = ((x + xn) * cross).sum() / (6 * area)
    cy = ((y + yn) * cross).sum() / (6 * area)
    sxx = ((x * x + x * xn + xn * xn) * cross).sum() / (12 * area) - cx * cx
    syy = ((y * y + y * yn + yn * yn) * cross).sum() / (12 * area) - cy * cy
    sxy = ((x * yn + 2 * x * y + 2 * xn * yn + xn * y) * cross).sum() / (24 * area) - cx * cy
    return np.array([cx, cy]), sxx, syy, sxy, abs(area)


def _axes(sxx: float, syy: float, sxy: float) -> tuple[float, float]:
    """Full major and minor axes, ``4 sqrt(eigenvalue)``, of the second moments."""
    evals = np.linalg.eigvalsh(np.array([[sxx, sxy], [sxy, syy]]))
    evals = np.clip(evals, 0.0, None)
    return float(4 * np.sqrt(evals[1])), float(4 * np.sqrt(evals[0]))
