"""Endoscope optics applied to a rendered frame and its depth buffer, in one vectorised pass.

:class:`EndoscopeOptics` turns a render (the surface colour) and PyBullet's depth
buffer of it into what a laparoscope shows, in the light's order: the light at
the scope tip, smoke, radial lens distortion (:class:`~lapctl.camera.LensDistortion`),
vignetting, motion blur and sensor noise. ``docs/concepts/optics.rst`` gives the
model of each step; a step whose parameters make it the identity is skipped.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike

from lapctl._validation import as_finite_vector, is_number
from lapctl.camera import CameraIntrinsics, LensDistortion
from lapctl.errors import ConfigurationError

__all__ = [
    "EndoscopeOptics",
    "depth_buffer_to_metric",
    "metric_to_depth_buffer",
    "depth_to_range",
    "incidence_cosine",
    "image_motion_px",
    "motion_blur_kernel",
    "OPTICS_LIMITS",
]


def depth_buffer_to_metric(depth_buffer: ArrayLike, near_m: float, far_m: float) -> np.ndarray:
    """PyBullet's (OpenGL's) nonlinear depth buffer in [0, 1] to metric depth along the axis.

    ``z = far·near / (far − (far − near)·b)``: 0 gives ``near_m``, 1 gives
    ``far_m``. Returns float32 metres, the depth along the optical axis (see
    :func:`depth_to_range` for the distance from the camera centre).

    >>> [round(float(z), 6) for z in depth_buffer_to_metric([0.0, 1.0], 0.002, 1.0)]
    [0.002, 1.0]

    Raises:
        ConfigurationError: Planes not ``0 < near < far``, or a buffer value
            that is not finite or lies outside [0, 1].
    """
    _check_planes(near_m, far_m)
    b = _numbers(depth_buffer, np.float32, "depth buffer")
    if not np.isfinite(b).all():
        raise ConfigurationError("depth buffer must be finite (no NaN or infinity)")
    if b.size and (b.min() < 0.0 or b.max() > 1.0):
        raise ConfigurationError(
            f"depth buffer values must lie in [0, 1] (PyBullet's buffer), got "
            f"[{float(b.min()):g}, {float(b.max()):g}]"
        )
    b64 = b.astype(np.float64)  # float32 here loses 1e-5 of the depth near the far plane
    return (far_m * near_m / (far_m - (far_m - near_m) * b64)).astype(np.float32)


def metric_to_depth_buffer(depth_m: ArrayLike, near_m: float, far_m: float) -> np.ndarray:
    """The inverse of :func:`depth_buffer_to_metric`: metric depth to the buffer's [0, 1].

    For synthetic depth maps (tests, figures). Depths outside ``[near_m, far_m]``
    are refused.

    >>> b = metric_to_depth_buffer([0.002, 0.07, 1.0], 0.002, 1.0)
    >>> [round(float(v), 4) for v in b], [round(float(z), 6) for z in depth_buffer_to_metric(b, 0.002, 1.0)]
    ([0.0, 0.9734, 1.0], [0.002, 0.07, 1.0])
    """
    _check_planes(near_m, far_m)
    z = _numbers(depth_m, np.float64, "depth")
    if not np.isfinite(z).all() or (z.size and (z.min() < near_m or z.max() > far_m)):
        raise ConfigurationError(f"depth must be finite and within [{near_m:g}, {far_m:g}] m")
    return ((far_m - far_m * near_m / z) / (far_m - near_m)).astype(np.float32)


def _check_planes(near_m: float, far_m: float) -> None:
    if not (is_number(near_m) and is_number(far_m) and 0 < near_m < far_m < math.inf):
        raise ConfigurationError(f"need 0 < near_m < far_m, got {near_m!r}, {far_m!r}")


def _numbers(value: ArrayLike, dtype: type, what: str) -> np.ndarray:
    try:
        return np.asarray(value, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise ConfigurationError(f"{what} must be numbers, got {value!r:.60}") from exc


@functools.lru_cache(maxsize=32)
def _rays(cam: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per pixel: x/z and y/z of the ray (each broadcastable) and its length over z, float32."""
    a = ((np.arange(cam.width, dtype=np.float64) - cam.cx) / cam.fx)[None, :]
    b = ((np.arange(cam.height, dtype=np.float64) - cam.cy) / cam.fy)[:, None]
    norm = np.sqrt(1.0 + a * a + b * b)
    out = (a.astype(np.float32), b.astype(np.float32), norm.astype(np.float32))
    for arr in out:
        arr.setflags(write=False)
    return out


def depth_to_range(depth_m: ArrayLike, cam: CameraIntrinsics) -> np.ndarray:
    """Depth along the optical axis (H, W) to the distance of each pixel's point from the camera.

    >>> cam = CameraIntrinsics(9, 9)
    >>> r = depth_to_range(np.full((9, 9), 0.1), cam)
    >>> round(float(r[4, 4]), 6), bool(r[0, 0] > r[4, 4])
    (0.1, True)
    """
    z = _depth_map(depth_m, cam)
    return z * _rays(cam)[2]


def _depth_map(depth_m: ArrayLike, cam: CameraIntrinsics) -> np.ndarray:
    """``depth_m`` as a float32 (H, W) map of finite depths > 0 (ConfigurationError else)."""
    z = _numbers(depth_m, np.float32, "depth")
    if z.shape != (cam.height, cam.width):
        raise ConfigurationError(
            f"depth must have the camera's shape {(cam.height, cam.width)}, got {z.shape}"
        )
    if not np.isfinite(z).all() or z.min() <= 0:
        raise ConfigurationError("depth must be finite and > 0 everywhere")
    return z


def _edge_aware_gradient(z: np.ndarray, axis: int) -> np.ndarray:
    """Central differences of ``z``, one-sided across depth edges.

    Where the forward and backward differences disagree by more than 5 % of the
    depth (the instrument in front of the tissue), the smaller one: ``np.gradient``
    and ``cv2.Sobel`` difference across edges, which tilts the normals on both sides.
    """
    d = np.diff(z, axis=axis)
    if axis == 1:
        forward = np.concatenate([d, d[:, -1:]], axis=1)
        backward = np.concatenate([d[:, :1], d], axis=1)
    else:
        forward = np.concatenate([d, d[-1:]], axis=0)
        backward = np.concatenate([d[:1], d], axis=0)
    grad = forward + backward
    grad *= np.float32(0.5)
    edge = np.abs(forward - backward) > np.float32(0.05) * z
    if edge.any():
        one_sided = np.where(np.abs(forward) < np.abs(backward), forward, backward)
        grad[edge] = one_sided[edge]
    return grad


def incidence_cosine(
    depth_m: ArrayLike, cam: CameraIntrinsics, smoothing_px: float = 0.0
) -> np.ndarray:
    r"""Cosine of the angle between each pixel's surface normal and the ray back to the camera.

    The normal is that of the surface the depth map describes, from its
    gradient: with :math:`a = (u - c_x)/f`, :math:`b = (v - c_y)/f` and
    :math:`z_u, z_v` the depth's derivatives along the image axes, the cross
    product of the point's derivatives is proportional to
    :math:`n = (-z_u, -z_v, a z_u + b z_v + z/f)` and

    .. math::

       \cos\theta = \frac{z/f}{\lVert n \rVert \sqrt{1 + a^2 + b^2}}

    (a closed form, so no 3-channel cross product per pixel is needed). A light
    at the camera centre meets a surface facing the camera at 1, a grazing one
    near 0. ``smoothing_px`` blurs the depth's gradient (twice a box filter,
    close to a Gaussian of that standard deviation in pixels) so that a
    triangle mesh's facets do not show.

    >>> cam = CameraIntrinsics(33, 33)
    >>> cos = incidence_cosine(np.full((33, 33), 0.1), cam)   # a plane facing the camera
    >>> round(float(cos[16, 16]), 6), round(float(cos[16, 0]), 4)  # centre, edge: cos = z / r
    (1.0, 0.8273)
    """
    z = _depth_map(depth_m, cam)
    if not (is_number(smoothing_px) and 0 <= smoothing_px <= 100):
        raise ConfigurationError(f"smoothing_px must be in [0, 100], got {smoothing_px!r}")
    return _incidence_cosine(z, cam, float(smoothing_px))


def _incidence_cosine(z: np.ndarray, cam: CameraIntrinsics, smoothing_px: float) -> np.ndarray:
    """:func:`incidence_cosine` of a checked float32 depth map."""
    zu = _edge_aware_gradient(z, 1)
    zv = _edge_aware_gradient(z, 0)
    if smoothing_px > 0:
        # two box filters of width w: variance (w² - 1) / 6, close to a Gaussian's,
        # at a cost that does not grow with the width (cv2.GaussianBlur's does)
        w = max(1, round(math.sqrt(6 * smoothing_px**2 + 1)))
        zu = cv2.blur(cv2.blur(zu, (w, w)), (w, w))
        zv = cv2.blur(cv2.blur(zv, (w, w)), (w, w))
    a, b, norm = _rays(cam)
    z_f = z * np.float32(1.0 / cam.fx)
    nz = a * zu
    nz += b * zv
    nz += z_f
    n_len = zu * zu
    n_len += zv * zv
    n_len += nz * nz
    np.sqrt(n_len, out=n_len)
    n_len *= norm
    np.divide(z_f, n_len, out=z_f)
    return np.clip(z_f, 0.0, 1.0, out=z_f)


def motion_blur_kernel(motion_px: ArrayLike) -> np.ndarray:
    """A normalised line kernel (float32, odd square) along the motion ``(du, dv)`` in pixels.

    The kernel is the segment from ``-motion/2`` to ``+motion/2`` (the image
    point's path during the exposure), sampled at four points per pixel and
    splatted bilinearly onto the pixel grid, so its second moment is that of
    a segment of the motion's length. (``cv2.line`` draws both end pixels,
    which makes a short streak a pixel too long, hence the sampling here.) A
    motion under half a pixel gives the 1x1 identity kernel.

    >>> k = motion_blur_kernel([4.0, 0.0])
    >>> k.shape, round(float(k.sum()), 6), bool(k[k.shape[0] // 2].sum() > 0.99)
    ((7, 7), 1.0, True)
    """
    m = as_finite_vector(motion_px, 2, "motion_px")
    length = float(np.hypot(*m))
    if length < 0.5:
        return np.ones((1, 1), dtype=np.float32)
    n = 2 * int(math.ceil(length / 2)) + 3
    c = (n - 1) / 2
    samples = max(2, int(math.ceil(4 * length)))
    t = (np.arange(samples) + 0.5) / samples - 0.5  # midpoints along the segment
    x, y = c + t * m[0], c + t * m[1]
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    kernel = np.zeros((n, n), dtype=np.float64)
    for dx, dy, w in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)),
                      (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):  # fmt: skip
        np.add.at(kernel, (y0 + dy, x0 + dx), w)
    return (kernel / kernel.sum()).astype(np.float32)


def image_motion_px(
    cam: CameraIntrinsics,
    world_T_camera_before: ArrayLike,
    world_T_camera_after: ArrayLike,
    depth_m: float,
) -> np.ndarray:
    """How far (du, dv) px the scene at the image centre moved in the image between two poses.

    The point seen at the principal point at ``depth_m`` from the first pose is
    projected from the second; the difference is the pixel motion that
    :meth:`EndoscopeOptics.apply` blurs along. (A roll about the optical axis
    does not move the centre and gives no blur.)

    >>> import numpy as np
    >>> before, after = np.eye(4), np.eye(4)
    >>> after[0, 3] = 0.001                      # 1 mm to the right at 0.1 m depth
    >>> image_motion_px(CameraIntrinsics(128, 128), before, after, 0.1).round(3).tolist()
    [-0.914, 0.0]
    """
    Ta = np.asarray(world_T_camera_before, dtype=float)
    Tb = np.asarray(world_T_camera_after, dtype=float)
    for name, T in (("world_T_camera_before", Ta), ("world_T_camera_after", Tb)):
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise ConfigurationError(f"{name} must be a finite 4x4 pose, got shape {T.shape}")
    if not (is_number(depth_m) and 0 < depth_m < math.inf):
        raise ConfigurationError(f"depth_m must be a finite number > 0, got {depth_m!r}")
    world = Ta[:3, :3] @ np.array([0.0, 0.0, float(depth_m)]) + Ta[:3, 3]
    p_cam = Tb[:3, :3].T @ (world - Tb[:3, 3])
    if p_cam[2] <= 0:
        raise ConfigurationError("the scene point left the front of the camera between the poses")
    uv = cam.project(p_cam[None, :])[0]
    return uv - np.array([cam.cx, cam.cy])


@functools.lru_cache(maxsize=1)
def _normal_quantiles() -> np.ndarray:
    """The 65536 midpoint quantiles of the unit normal, scaled to unit variance (float32)."""
    from scipy.special import ndtri

    q = ndtri((np.arange(65536) + 0.5) / 65536).astype(np.float32)
    q /= q.std()
    q.setflags(write=False)
    return q


def _standard_normal(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Unit Gaussian float32 samples from ``rng`` by inverse-transform sampling.

    Each sample is the quantile of a uniform 16-bit integer: a Gaussian in
    65536 steps of about 1e-4 standard deviations near the mean, with tails
    cut at 4.3. ``Generator.standard_normal`` gives the same distribution to
    well within a grey level of sensor noise, but costs three to four times
    as much here, and the noise is the largest part of the optics' cost.
    """
    index = rng.integers(0, 65536, size=shape, dtype=np.uint16)
    return _normal_quantiles()[index]


@functools.lru_cache(maxsize=32)
def _vignetting_map(cam: CameraIntrinsics, strength: float) -> np.ndarray:
    u = np.arange(cam.width, dtype=np.float64)[None, :] - cam.cx
    v = np.arange(cam.height, dtype=np.float64)[:, None] - cam.cy
    rho2 = (u * u + v * v) / (cam.cx**2 + cam.cy**2)
    vmap = np.repeat((1.0 - strength * rho2).astype(np.float32)[..., None], 3, axis=2)
    vmap.setflags(write=False)
    return vmap


def check_rgb(image: Any, name: str, shape: tuple[int, int] | None = None) -> None:
    """ConfigurationError unless ``image`` is a uint8 (H, W, 3) array (of ``shape`` if given)."""
    if not (isinstance(image, np.ndarray) and image.dtype == np.uint8):
        got = getattr(image, "dtype", type(image).__name__)
        raise ConfigurationError(f"{name} must be a uint8 RGB array (H, W, 3), got {got}")
    if image.ndim != 3 or image.shape[2] != 3 or shape not in (None, image.shape[:2]):
        want = "(H, W, 3)" if shape is None else f"{(*shape, 3)} (the camera's)"
        raise ConfigurationError(f"{name} must have shape {want}, got {image.shape}")


#: The accepted range of each numeric parameter of :class:`EndoscopeOptics`.
OPTICS_LIMITS = {
    "light_gain": (0.0, 20.0),
    "ambient": (0.0, 1.0),
    "vignetting": (0.0, 1.0),
    "noise_std": (0.0, 0.5),
    "shot_noise": (0.0, 0.1),
    "exposure_fraction": (0.0, 1.0),
    "smoke_density_per_m": (0.0, 1e4),
    "normal_smoothing": (0.0, 0.1),
}


@dataclass(frozen=True)
class EndoscopeOptics:
    r"""The endoscope's light, lens and sensor (``docs/concepts/optics.rst`` gives the model).

    The defaults are a plausible 0° laparoscope at the task's working distance.

    Args:
        light_gain: The light's gain :math:`P` at ``reference_distance_m`` at
            normal incidence, in [0, 20] (1: a wall facing the scope there shows
            its rendered colour, plus ambient).
        reference_distance_m: :math:`d_\mathrm{ref}` (m), in (0, 1] (the default is
            the tissue's distance from the scope's home position).
        ambient: Ambient level :math:`a` (light not from the tip), in [0, 1].
        vignetting: Strength :math:`s` of :math:`V = 1 - s\rho^2`, in [0, 1].
        distortion: The lens (the default is a mild barrel).
        noise_std: Read noise :math:`\sigma_r` in intensity units (1 is white),
            in [0, 0.5] (0.01 is about 2.5 grey levels).
        shot_noise: Shot-noise factor :math:`k_s` (variance per unit intensity),
            in [0, 0.1].
        exposure_fraction: Fraction of the step's pixel motion that falls in the
            exposure (sets the blur length), in [0, 1].
        smoke_density_per_m: Smoke extinction :math:`\beta` (1/m), in [0, 10000]
            (at 10 cm, 3 /m is a light haze, 8 /m halves the contrast).
        smoke_color: Airlight :math:`L_a`, RGB in [0, 1].
        normal_smoothing: Standard deviation of the blur of the depth gradient
            that gives the normals, as a fraction of the image width, in [0, 0.1]
            (so the look does not depend on the resolution).

    Example:
        >>> cam = CameraIntrinsics(32, 32)
        >>> frame = np.full((32, 32, 3), 200, dtype=np.uint8)
        >>> near = metric_to_depth_buffer(np.full((32, 32), 0.05), cam.near_m, cam.far_m)
        >>> far = metric_to_depth_buffer(np.full((32, 32), 0.10), cam.near_m, cam.far_m)
        >>> optics = EndoscopeOptics()
        >>> a = optics.apply(frame, near, cam, rng=np.random.default_rng(0))
        >>> b = optics.apply(frame, far, cam, rng=np.random.default_rng(0))
        >>> bool(a[16, 16].mean() > b[16, 16].mean())   # a farther wall is darker
        True
        >>> bool((EndoscopeOptics.off().apply(frame, near, cam) == frame).all())
        True
    """

    light_gain: float = 1.0
    reference_distance_m: float = 0.1
    ambient: float = 0.1
    vignetting: float = 0.35
    distortion: LensDistortion = field(default_factory=lambda: LensDistortion(k1=-0.12, k2=0.01))
    noise_std: float = 0.01
    shot_noise: float = 1e-4
    exposure_fraction: float = 0.3
    smoke_density_per_m: float = 0.0
    smoke_color: tuple[float, float, float] = (0.82, 0.80, 0.78)
    normal_smoothing: float = 0.01

    def __post_init__(self) -> None:
        for name, (low, high) in OPTICS_LIMITS.items():
            v = getattr(self, name)
            if not (is_number(v) and math.isfinite(v) and low <= v <= high):
                raise ConfigurationError(
                    f"{name} must be a number in [{low:g}, {high:g}], got {v!r}"
                )
        d = self.reference_distance_m
        if not (is_number(d) and math.isfinite(d) and 0 < d <= 1.0):
            raise ConfigurationError(f"reference_distance_m must be a number in (0, 1], got {d!r}")
        if not isinstance(self.distortion, LensDistortion):
            raise ConfigurationError(
                f"distortion must be a LensDistortion, got {type(self.distortion).__name__}"
            )
        color = as_finite_vector(self.smoke_color, 3, "smoke_color")
        if color.min() < 0 or color.max() > 1:
            raise ConfigurationError(f"smoke_color must be RGB in [0, 1], got {color.tolist()}")
        object.__setattr__(self, "smoke_color", tuple(float(c) for c in color))

    @classmethod
    def off(cls) -> EndoscopeOptics:
        """Parameters under which :meth:`apply` returns its input unchanged (even light, no lens)."""
        return cls(
            light_gain=0.0,
            ambient=1.0,
            vignetting=0.0,
            distortion=LensDistortion(),
            noise_std=0.0,
            shot_noise=0.0,
            exposure_fraction=0.0,
            smoke_density_per_m=0.0,
        )

    def apply(
        self,
        rgb: np.ndarray,
        depth_buffer: ArrayLike,
        cam: CameraIntrinsics,
        *,
        rng: np.random.Generator | None = None,
        motion_px: ArrayLike = (0.0, 0.0),
    ) -> np.ndarray:
        """The frame as the endoscope shows it.

        Args:
            rgb: The rendered frame, uint8 (H, W, 3), the surface colour.
            depth_buffer: PyBullet's depth buffer of the same render, (H, W) in
                [0, 1], with ``cam``'s near and far planes.
            cam: The camera the frame was rendered with. A camera with a lens
                (:attr:`~lapctl.camera.CameraIntrinsics.lens`) is accepted when
                its lens is this optics' ``distortion`` (one calibration for
                the image and the points); the frame is its pinhole render.
            rng: The generator of the sensor noise; required when there is noise.
            motion_px: The image motion (du, dv) in pixels over the step
                (:func:`image_motion_px`); blurred over ``exposure_fraction`` of it.

        Returns:
            uint8 (H, W, 3), a new array.

        Raises:
            ConfigurationError: A frame or depth buffer of another shape or type,
                non-finite values, a motion longer than the image, noise
                without ``rng``, or a camera whose lens is not ``distortion``.
        """
        if not isinstance(cam, CameraIntrinsics):
            raise ConfigurationError(f"cam must be a CameraIntrinsics, got {type(cam).__name__}")
        if cam.lens is not None:
            if cam.lens != self.distortion:
                raise ConfigurationError(
                    f"the camera's lens {cam.lens} is not the optics' distortion "
                    f"{self.distortion}: the image and the points must share one calibration"
                )
            cam = cam.pinhole
        check_rgb(rgb, "rgb", (cam.height, cam.width))
        noisy = self.noise_std > 0 or self.shot_noise > 0
        if noisy and not isinstance(rng, np.random.Generator):
            raise ConfigurationError(
                "sensor noise needs rng, a numpy.random.Generator (for example the env's "
                f"np_random), got {type(rng).__name__}"
            )
        motion = as_finite_vector(motion_px, 2, "motion_px")
        blur = motion * self.exposure_fraction
        if np.hypot(*blur) > max(cam.width, cam.height):
            raise ConfigurationError(
                f"the blur length {np.hypot(*blur):.1f} px exceeds the image "
                f"({cam.width}x{cam.height}); motion_px is {motion.tolist()}"
            )
        z = depth_buffer_to_metric(depth_buffer, cam.near_m, cam.far_m)  # finite, in [near, far]
        if z.shape != (cam.height, cam.width):
            raise ConfigurationError(
                f"depth_buffer must have the camera's shape {(cam.height, cam.width)}, "
                f"got {z.shape}"
            )
        lit = self.light_gain > 0 or self.ambient != 1.0
        smoky = self.smoke_density_per_m > 0
        blurred = bool(np.hypot(*blur) >= 0.5)
        if not (lit or smoky or noisy or blurred or self.vignetting > 0 or
                not self.distortion.is_identity):  # fmt: skip
            return rgb.copy()
        # Intensities on the 0-255 scale in float32; per-pixel factors are (H, W)
        # maps merged to three channels for OpenCV's arithmetic (faster than
        # NumPy's broadcasting here).
        r = z * _rays(cam)[2]  # distance of each pixel's point from the tip (m)
        factor: np.ndarray | None = None
        if lit:
            factor = np.float32(self.reference_distance_m) / r
            factor *= factor
            factor *= _incidence_cosine(z, cam, self.normal_smoothing * cam.width)
            factor *= np.float32(self.light_gain)
            factor += np.float32(self.ambient)
        if smoky:
            transmission = cv2.exp(r * np.float32(-self.smoke_density_per_m))
            factor = transmission if factor is None else factor * transmission
        img: np.ndarray
        if factor is None:
            img = rgb.astype(np.float32)
        else:
            img = cv2.multiply(rgb, cv2.merge([factor, factor, factor]), dtype=cv2.CV_32F)
        if smoky:
            haze = 1.0 - transmission
            img += cv2.merge([haze * np.float32(255.0 * c) for c in self.smoke_color])
        if not self.distortion.is_identity:
            img = self.distortion.warp(img, cam)
        if self.vignetting > 0:
            img = cv2.multiply(img, _vignetting_map(cam, float(self.vignetting)))
        if blurred:
            img = cv2.filter2D(img, -1, motion_blur_kernel(blur), borderType=cv2.BORDER_REFLECT)
        if noisy and isinstance(rng, np.random.Generator):  # (checked above)
            noise = _standard_normal(rng, img.shape)
            if self.shot_noise > 0:  # variance 255² (σ_r² + k_s I/255) on the 0-255 scale
                var = np.clip(img, 0.0, None) * np.float32(255.0 * self.shot_noise)
                var += np.float32((255.0 * self.noise_std) ** 2)
                noise *= cv2.sqrt(var)
            else:
                noise *= np.float32(255.0 * self.noise_std)
            img += noise
        np.clip(img, 0.0, 255.0, out=img)
        return np.rint(img, out=img).astype(np.uint8)
