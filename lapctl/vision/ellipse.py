"""Ellipse fit from the image moments of a weight map (the paper's Sect. 4).

The full axes are ``4 sqrt(lambda)`` of the weight covariance (exact for a
filled ellipse); pixels are point weights at their centres, pixel ``i``
covering ``[i - 0.5, i + 0.5]`` as in :class:`lapctl.camera.CameraIntrinsics`
(the bias this leaves: ``docs/concepts/vision.rst``, "Moment ellipse").
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import cv2
import numpy as np
from numpy.typing import ArrayLike

from lapctl.errors import VisionError

__all__ = ["Ellipse", "fit_ellipse_moments", "ellipse_from_moments"]


class Ellipse(NamedTuple):
    """An ellipse in pixel coordinates: ``center``, ``major``, ``minor``, ``angle``."""

    #: Centre ``(u, v)`` in pixels (OpenCV pixel centres).
    center: tuple[float, float]
    #: Full length of the major axis (px).
    major: float
    #: Full length of the minor axis (px), ``minor <= major``.
    minor: float
    #: Direction of the major axis (rad), from the ``+u`` axis towards ``+v``
    #: (clockwise on screen), in ``(-pi/2, pi/2]``.
    angle: float


def ellipse_from_moments(
    m00: float,
    m10: float,
    m01: float,
    mu20: float,
    mu11: float,
    mu02: float,
    offset: tuple[float, float] = (0.0, 0.0),
) -> Ellipse | None:
    """Ellipse from raw first and central second moments (as :func:`cv2.moments` names them).

    Args:
        m00: Zeroth moment (total weight).
        m10: First moment in ``u``.
        m01: First moment in ``v``.
        mu20: Second central moment in ``u`` (not normalised by ``m00``).
        mu11: Mixed second central moment.
        mu02: Second central moment in ``v``.
        offset: Pixel position of the moment origin in the full image.

    Returns:
        The ellipse, or ``None`` when ``m00`` is not positive and finite.

    Example:
        >>> e = ellipse_from_moments(1.0, 3.0, 4.0, 0.0, 0.0, 0.0)
        >>> e.center, e.major
        ((3.0, 4.0), 0.0)
    """
    try:
        m00, m10, m01, mu20, mu11, mu02 = (float(v) for v in (m00, m10, m01, mu20, mu11, mu02))
        ou, ov = (float(v) for v in offset)
    except (TypeError, ValueError) as exc:
        raise VisionError(f"moments and offset must be numbers: {exc}") from exc
    if not (math.isfinite(m00) and m00 > 0.0):
        return None
    cu, cv = m10 / m00 + ou, m01 / m00 + ov
    a, b, c = mu20 / m00, mu11 / m00, mu02 / m00
    half_trace = 0.5 * (a + c)
    root = math.sqrt(max(0.0, 0.25 * (a - c) ** 2 + b * b))
    lam1 = half_trace + root
    if lam1 < -1e-9 * max(1.0, abs(a) + abs(c)):  # beyond rounding: no weight map has these
        raise VisionError(
            f"central moments ({mu20}, {mu11}, {mu02}) are not those of a non-negative map"
        )
    lam1 = max(lam1, 0.0)
    lam2 = max(half_trace - root, 0.0)
    angle = 0.5 * math.atan2(2.0 * b, a - c)
    if angle <= -math.pi / 2:
        angle += math.pi
    values = (cu, cv, lam1, lam2, angle)
    if not all(math.isfinite(v) for v in values):
        return None
    return Ellipse((cu, cv), 4.0 * math.sqrt(lam1), 4.0 * math.sqrt(lam2), angle)


def fit_ellipse_moments(weights: ArrayLike) -> Ellipse | None:
    """Fit an ellipse to a 2-D non-negative weight map by its image moments.

    Args:
        weights: ``(H, W)`` map of finite, non-negative weights (any real dtype;
            a back-projected uint8 probability map works as it is).

    Returns:
        The :class:`Ellipse` (centre in pixels, full axis lengths, angle in
        radians), or ``None`` when the map holds no weight (all zeros).

    Raises:
        VisionError: When ``weights`` is not numeric, not 2-D, empty, or holds
            negative or non-finite values.

    Example:
        >>> import numpy as np, cv2
        >>> w = np.zeros((64, 64), np.uint8)
        >>> _ = cv2.ellipse(w, (32, 20), (15, 6), 0, 0, 360, 255, -1)
        >>> e = fit_ellipse_moments(w)
        >>> [round(c, 1) for c in e.center], round(e.major), round(e.minor)
        ([32.0, 20.0], 31, 13)

        (OpenCV draws semi-axes 15 and 6 as 31 and 13 pixels across.)
        >>> fit_ellipse_moments(np.zeros((4, 4))) is None
        True
    """
    m = cv2.moments(_as_weight_map(weights))
    if not m["m00"] > 0.0:
        return None
    if not math.isfinite(m["m00"]):
        raise VisionError("weights are too large: their sum overflows")
    return ellipse_from_moments(m["m00"], m["m10"], m["m01"], m["mu20"], m["mu11"], m["mu02"])


def _as_weight_map(weights: Any) -> np.ndarray:
    bad = f"weights must be a 2-D numeric array, got {type(weights).__name__}"
    if isinstance(weights, (str, bytes)) or weights is None:
        raise VisionError(bad)
    try:
        raw = np.asarray(weights)
        w = None if np.iscomplexobj(raw) else np.array(raw, dtype=np.float64, copy=True)
    except (TypeError, ValueError) as exc:
        raise VisionError(bad) from exc
    if w is None:
        raise VisionError("weights must be real, got a complex array")
    if w.ndim != 2:
        raise VisionError(f"weights must be 2-D (H, W), got shape {w.shape}")
    if w.size == 0:
        raise VisionError(f"weights must not be empty, got shape {w.shape}")
    if not np.all(np.isfinite(w)):
        raise VisionError("weights must be finite (no NaN or inf)")
    if np.any(w < 0):
        raise VisionError("weights must be non-negative")
    return w
