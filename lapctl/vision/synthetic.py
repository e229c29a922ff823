"""Synthetic laparoscope-like frames with exact ground truth (tests, benchmarks, docs).

The scene follows the simulator's colours: red tissue (plain, or textured with
darker vessels and specular highlights), a green marker disc seen as an
ellipse, a near-black instrument shaft with a steel-grey jaw. Shapes are drawn
by exact area coverage (``supersample`` squared samples per pixel) and blended, so
the ground-truth centre and axes are known to a small fraction of a pixel.

>>> import numpy as np
>>> rng = np.random.default_rng(0)
>>> bg = tissue_background((64, 64), rng, textured=True)
>>> frame = draw_ellipse(bg, (30.0, 20.0), 12.0, 8.0, 0.3, MARKER_RGB)
>>> frame.shape, frame.dtype.name
((64, 64, 3), 'uint8')
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from lapctl.errors import ConfigurationError
from lapctl.task import MARKER_RGBA, PAIR_MARKER_RGBA


def _rgb(rgba: tuple[float, ...]) -> tuple[int, int, int]:
    """An RGBA colour (0-1) as uint8 RGB."""
    r, g, b = (int(round(255 * c)) for c in rgba[:3])
    return r, g, b


__all__ = [
    "MARKER_RGB",
    "PAIR_MARKER_RGB",
    "SHAFT_RGB",
    "JAW_RGB",
    "TISSUE_RGB",
    "tissue_background",
    "ellipse_coverage",
    "draw_ellipse",
    "draw_instrument",
    "degrade",
]

#: Marker colour of the simulator (:data:`lapctl.task.MARKER_RGBA`) as uint8 RGB: (13, 217, 64).
MARKER_RGB: tuple[int, int, int] = _rgb(MARKER_RGBA)
#: Marker colour of the second (right) instrument (:data:`lapctl.task.PAIR_MARKER_RGBA`) as
#: uint8 RGB: (26, 115, 242).
PAIR_MARKER_RGB: tuple[int, int, int] = _rgb(PAIR_MARKER_RGBA)
#: Shaft colour (0.08, 0.08, 0.09).
SHAFT_RGB = (20, 20, 23)
#: Jaw colour (0.75, 0.77, 0.8).
JAW_RGB = (191, 196, 204)
#: Base tissue colour.
TISSUE_RGB = (185, 45, 40)


def tissue_background(
    shape: tuple[int, int], rng: np.random.Generator, *, textured: bool = False
) -> np.ndarray:
    """A red tissue background, plain (scenario A) or textured (scenario B).

    Args:
        shape: ``(H, W)``.
        rng: Random generator (texture, vessels, highlights).
        textured: Add low-frequency shading, dark vessels and specular highlights.

    Returns:
        uint8 RGB frame.
    """
    h, w = int(shape[0]), int(shape[1])
    img = np.empty((h, w, 3), np.float64)
    img[:] = TISSUE_RGB
    if textured:
        scale = max(h, w) / 128.0
        shade = np.asarray(
            cv2.GaussianBlur(rng.normal(0.0, 1.0, (h, w)), (0, 0), 6.0 * scale), np.float64
        )
        shade /= max(1e-9, float(np.abs(shade).max()))
        img *= (1.0 + 0.25 * shade)[..., None]
        vessels = np.zeros((h, w), np.float64)
        for _ in range(6):
            pts = np.cumsum(rng.normal(0.0, 12.0 * scale, (6, 2)), axis=0) + rng.uniform(0, [w, h])
            cv2.polylines(
                vessels, [pts.astype(np.int32)], False, 1.0, max(1, int(round(1.5 * scale)))
            )
        vessels = np.asarray(cv2.GaussianBlur(vessels, (0, 0), 0.8 * scale), np.float64)
        img *= (1.0 - 0.55 * np.clip(vessels, 0.0, 1.0))[..., None]
        spec = np.zeros((h, w), np.float64)
        for _ in range(8):
            c = (int(rng.uniform(0, w)), int(rng.uniform(0, h)))
            cv2.circle(spec, c, max(1, int(rng.uniform(1.0, 2.5) * scale)), 1.0, -1)
        spec = np.asarray(cv2.GaussianBlur(spec, (0, 0), 1.0 * scale), np.float64)
        img = img * (1 - spec[..., None]) + np.array([255.0, 235.0, 230.0]) * spec[..., None]
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def ellipse_coverage(
    shape: tuple[int, int],
    center: tuple[float, float],
    major: float,
    minor: float,
    angle: float,
    *,
    supersample: int = 8,
) -> np.ndarray:
    """Fraction of each pixel covered by an ellipse (full axes, pixel centres at integers).

    Args:
        shape: ``(H, W)``.
        center: ``(u, v)`` in pixels.
        major: Full major axis (px).
        minor: Full minor axis (px).
        angle: Major-axis direction (rad, from ``+u`` towards ``+v``).
        supersample: Samples per pixel side.

    Returns:
        float64 ``(H, W)`` coverage in [0, 1].
    """
    if not (major > 0 and minor > 0 and supersample >= 1):
        raise ConfigurationError("need major > 0, minor > 0 and supersample >= 1")
    h, w = int(shape[0]), int(shape[1])
    out = np.zeros((h, w), np.float64)
    r = 0.5 * max(major, minor) + 1.0
    u0, u1 = max(0, int(math.floor(center[0] - r))), min(w, int(math.ceil(center[0] + r)) + 1)
    v0, v1 = max(0, int(math.floor(center[1] - r))), min(h, int(math.ceil(center[1] + r)) + 1)
    if u1 <= u0 or v1 <= v0:
        return out
    s = int(supersample)
    offs = (np.arange(s) + 0.5) / s - 0.5
    uu = (np.arange(u0, u1)[:, None] + offs[None, :]).ravel()
    vv = (np.arange(v0, v1)[:, None] + offs[None, :]).ravel()
    du = uu[None, :] - center[0]
    dv = vv[:, None] - center[1]
    c, sn = math.cos(angle), math.sin(angle)
    a = du * c + dv * sn
    b = -du * sn + dv * c
    inside = (a / (0.5 * major)) ** 2 + (b / (0.5 * minor)) ** 2 <= 1.0
    cov = inside.reshape(v1 - v0, s, u1 - u0, s).mean(axis=(1, 3))
    out[v0:v1, u0:u1] = cov
    return out


def _blend(frame: np.ndarray, alpha: np.ndarray, rgb: tuple[int, int, int]) -> np.ndarray:
    f = frame.astype(np.float64)
    f = f * (1.0 - alpha[..., None]) + np.asarray(rgb, np.float64) * alpha[..., None]
    return np.clip(np.rint(f), 0, 255).astype(np.uint8)


def draw_ellipse(
    frame: np.ndarray,
    center: tuple[float, float],
    major: float,
    minor: float,
    angle: float,
    rgb: tuple[int, int, int] = MARKER_RGB,
) -> np.ndarray:
    """A copy of ``frame`` with an anti-aliased filled ellipse (e.g. the marker)."""
    alpha = ellipse_coverage(frame.shape[:2], center, major, minor, angle)
    return _blend(frame, alpha, rgb)


def _segment_coverage(
    shape: tuple[int, int], p0: np.ndarray, p1: np.ndarray, width: float
) -> np.ndarray:
    """Coverage of a flat-ended bar from ``p0`` to ``p1`` (a cylinder's silhouette)."""
    h, w = int(shape[0]), int(shape[1])
    s = 4  # samples per pixel side
    d = p1 - p0
    n = np.array([-d[1], d[0]]) / max(1e-12, float(np.hypot(*d))) * 0.5 * width
    corners = np.array([p0 + n, p1 + n, p1 - n, p0 - n])
    fine = np.rint(((corners + 0.5) * s - 0.5) * 16).astype(np.int32)
    canvas = np.zeros((h * s, w * s), np.uint8)
    cv2.fillPoly(canvas, [fine], 255, cv2.LINE_8, 4)
    return cv2.resize(canvas, (w, h), interpolation=cv2.INTER_AREA).astype(np.float64) / 255.0


def draw_instrument(
    frame: np.ndarray,
    tip: tuple[float, float],
    direction_rad: float,
    *,
    jaw_length_px: float,
    width_px: float,
    marker: bool = True,
) -> tuple[np.ndarray, tuple[float, float]]:
    """Draw a shaft from outside the image to ``tip``, its grey jaw, and optionally the marker.

    Args:
        frame: uint8 RGB background.
        tip: Distal end ``(u, v)`` of the jaw (px).
        direction_rad: Direction from the tip back along the shaft (rad).
        jaw_length_px: Jaw length (px).
        width_px: Shaft and jaw width (px).
        marker: Draw the green marker disc (minor/major 0.6) on the shaft, 1.2 jaw
            lengths from the tip.

    Returns:
        The frame and the jaw's centre ``(u, v)`` (the tip region's centre).
    """
    t = np.asarray(tip, np.float64)
    d = np.array([math.cos(direction_rad), math.sin(direction_rad)])
    far = t + d * 4.0 * max(frame.shape[:2])
    jaw_end = t + d * jaw_length_px
    out = _blend(frame, _segment_coverage(frame.shape[:2], jaw_end, far, width_px), SHAFT_RGB)
    out = _blend(out, _segment_coverage(frame.shape[:2], t, jaw_end, width_px), JAW_RGB)
    if marker:
        mc = t + d * 1.2 * jaw_length_px
        major = 1.6 * width_px
        out = draw_ellipse(out, (float(mc[0]), float(mc[1])), major, 0.6 * major, direction_rad)
    centre = t + d * 0.5 * jaw_length_px
    return out, (float(centre[0]), float(centre[1]))


def degrade(
    frame: np.ndarray, rng: np.random.Generator, *, noise_std: float = 0.0, blur_sigma: float = 0.0
) -> np.ndarray:
    """Gaussian blur then additive Gaussian noise (std in grey levels), clipped to uint8."""
    f = frame.astype(np.float64)
    if blur_sigma > 0:
        f = np.asarray(cv2.GaussianBlur(f, (0, 0), blur_sigma), np.float64)
    if noise_std > 0:
        f = f + rng.normal(0.0, noise_std, f.shape)
    return np.clip(np.rint(f), 0, 255).astype(np.uint8)
