"""From the tracked steel jaw to the point and size the marker would have (scenario C).

:func:`marker_from_jaw` recovers the jaw's 3-D axis from its moment ellipse
(:func:`jaw_axis_3d`) and projects the hidden marker disc placed on it, as the
environments compute the ground truth (``docs/concepts/vision.rst``,
"Marker-less mode"; ``benchmarks/perf_vision.py`` measures the result).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lapctl._validation import positive
from lapctl.camera import CameraIntrinsics, polygon_ellipse
from lapctl.errors import ConfigurationError
from lapctl.vision.detection import dark_mask
from lapctl.vision.estimate import InstrumentEstimate

__all__ = ["InstrumentGeometry", "marker_from_jaw", "jaw_axis_3d"]

_RECT = math.sqrt(12.0) / 4.0
_RIM_ANGLES = np.linspace(0.0, 2.0 * np.pi, 48, endpoint=False)
#: The tip-cap shift of the region's centre is h * (_CAP_SHIFT - _CAP_SHIFT_PX / w) (see
#: jaw_axis_3d).
_CAP_SHIFT = 0.64
_CAP_SHIFT_PX = 1.12


@dataclass(frozen=True)
class InstrumentGeometry:
    """Lengths of the instrument's tip (defaults: the lapctl grasper's URDF).

    Args:
        jaw_length_m: Length of the steel jaw.
        jaw_diameter_m: Diameter of the jaw (and shaft).
        marker_offset_m: Distance from the tool tip to the marker centre.
        marker_diameter_m: Marker disc diameter.
        shaft_towards_camera: Which of the two 3-D poses that fit the jaw's
            image to take: the shaft's end nearer the camera (laparoscopy: both
            enter through the abdominal wall) or farther.

    Raises:
        ConfigurationError: When a length is not a finite number > 0.
    """

    jaw_length_m: float = 0.02
    jaw_diameter_m: float = 0.005
    marker_offset_m: float = 0.025
    marker_diameter_m: float = 0.012
    shaft_towards_camera: bool = True

    def __post_init__(self) -> None:
        for name in ("jaw_length_m", "jaw_diameter_m", "marker_offset_m", "marker_diameter_m"):
            object.__setattr__(self, name, positive(getattr(self, name), name))
        if not isinstance(self.shaft_towards_camera, bool):
            raise ConfigurationError(
                f"shaft_towards_camera must be a bool, got {self.shaft_towards_camera!r}"
            )


def _darkness(frame: np.ndarray, u: float, v: float, r: int) -> float:
    h, w = frame.shape[:2]
    x0, x1 = max(0, int(u) - r), min(w, int(u) + r + 1)
    y0, y1 = max(0, int(v) - r), min(h, int(v) + r + 1)
    if x1 <= x0 or y1 <= y0:
        return 0.0
    return float(np.mean(dark_mask(frame[y0:y1, x0:x1])))


def _viewing_ray(camera: CameraIntrinsics, uv: np.ndarray) -> np.ndarray:
    return np.array([(uv[0] - camera.cx) / camera.fx, (uv[1] - camera.cy) / camera.fy, 1.0])


def jaw_axis_3d(
    center_px: np.ndarray,
    direction: np.ndarray,
    length_px: float,
    width_px: float,
    geometry: InstrumentGeometry,
    camera: CameraIntrinsics,
) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame 3-D points of the jaw's tip and shaft end (see the module docstring).

    Args:
        center_px: The jaw silhouette's centre (px).
        direction: Unit image vector from the jaw towards the shaft.
        length_px: Apparent length of the jaw (px).
        width_px: Apparent width of the jaw (px, > 0).
        geometry: The instrument's lengths.
        camera: Intrinsics of the frame's size.

    Returns:
        ``(tip, shaft_end)``, each ``(3,)`` metres in the camera frame.

    Example:
        >>> cam = CameraIntrinsics(512, 512)
        >>> g = InstrumentGeometry()
        >>> # a jaw parallel to the image plane 50 mm away: 20 mm long, 5 mm wide
        >>> f, z = cam.fx, 0.05
        >>> tip, end = jaw_axis_3d(np.array([cam.cx, cam.cy]), np.array([1.0, 0.0]),
        ...                        f * 0.02 / z, f * 0.005 / z, g, cam)
        >>> [round(float(v), 4) for v in (*tip, *end)]
        [-0.01, 0.0, 0.05, 0.01, 0.0, 0.05]
    """
    g = geometry
    depth = camera.fx * g.jaw_diameter_m / width_px

    def ends(mid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r_tip = _viewing_ray(camera, mid - 0.5 * length_px * direction)
        r_end = _viewing_ray(camera, mid + 0.5 * length_px * direction)
        diff, total = r_end - r_tip, r_end + r_tip
        # |(Z + d) r_end - (Z - d) r_tip|^2 = L^2  <=>  a d^2 + b d + c = 0
        a = float(total @ total)
        b = 2.0 * depth * float(diff @ total)
        c = depth * depth * float(diff @ diff) - g.jaw_length_m**2
        disc = b * b - 4.0 * a * c
        if c < 0.0 and disc >= 0.0:  # the usual case: one root each way
            root = math.sqrt(disc)
            d = (-b - root) / (2 * a) if g.shaft_towards_camera else (-b + root) / (2 * a)
        else:  # the jaw looks longer than it can be at that depth (noise): closest fit
            d = -b / (2 * a)
        d = float(np.clip(d, -0.9 * depth, 0.9 * depth))
        return (depth - d) * r_tip, (depth + d) * r_end

    # Solve from the centre as measured, then from the centre moved back by the
    # tip-cap shift h * (0.64 - 1.12 px / w), fitted against ground truth
    # (docs/concepts/vision.rst, "Marker-less mode").
    tip, end = ends(center_px)
    axis = (end - tip) / max(float(np.linalg.norm(end - tip)), 1e-12)
    ray = (tip + end) / max(float(np.linalg.norm(tip + end)), 1e-12)
    h = 0.5 * width_px * abs(float(axis @ ray))
    shift = h * max(0.0, _CAP_SHIFT - _CAP_SHIFT_PX / width_px)
    return ends(center_px + shift * direction)


def marker_from_jaw(
    jaw: InstrumentEstimate,
    frame: np.ndarray,
    geometry: InstrumentGeometry,
    camera: CameraIntrinsics,
    previous_direction: np.ndarray | None = None,
    *,
    shaft_direction: np.ndarray | None = None,
) -> tuple[InstrumentEstimate, np.ndarray]:
    """Marker-equivalent estimate from a jaw estimate (see the module docstring).

    Args:
        jaw: The jaw's estimate (found).
        frame: The frame it was measured in (to find the shaft's side).
        geometry: The instrument's lengths.
        camera: Intrinsics of the frame's size.
        previous_direction: Unit vector from the jaw towards the shaft in the
            last frame, used when the shaft's side is ambiguous.
        shaft_direction: An image vector towards the shaft's side known from
            elsewhere (:class:`~lapctl.vision.PairTipTracker`: each instrument's
            shaft direction); it picks the side instead of the frame's darkness.

    Returns:
        The marker-equivalent estimate (centre, major and minor axes and
        orientation of the projected disc) and the unit vector towards the shaft.
    """
    if not jaw.found:
        return jaw, (np.zeros(2) if previous_direction is None else previous_direction)
    length_px = jaw.major * _RECT
    width_px = max(jaw.minor * _RECT, 1.0)
    axis = np.array([math.cos(jaw.angle), math.sin(jaw.angle)])
    reach = 0.5 * length_px + 0.75 * width_px + 1.0
    r = max(1, int(round(0.5 * width_px)))
    c = jaw.center
    p_end, m_end = c + reach * axis, c - reach * axis
    plus = _darkness(frame, float(p_end[0]), float(p_end[1]), r)
    minus = _darkness(frame, float(m_end[0]), float(m_end[1]), r)
    if shaft_direction is not None:
        direction = axis if float(axis @ np.asarray(shaft_direction, dtype=float)) >= 0 else -axis
    elif abs(plus - minus) > 0.1 or previous_direction is None:
        direction = axis if plus >= minus else -axis
    else:
        direction = axis if float(axis @ previous_direction) >= 0 else -axis
    g = geometry
    tip, end = jaw_axis_3d(c, direction, length_px, width_px, g, camera)
    shaft = (end - tip) / max(float(np.linalg.norm(end - tip)), 1e-12)
    centre_3d = tip + g.marker_offset_m * shaft
    # the rim of a disc normal to the shaft, as the environments project it
    e1 = np.cross(shaft, [0.0, 0.0, 1.0])
    if np.linalg.norm(e1) < 1e-9:
        e1 = np.array([1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(shaft, e1)
    rim = centre_3d + 0.5 * g.marker_diameter_m * (
        np.cos(_RIM_ANGLES)[:, None] * e1 + np.sin(_RIM_ANGLES)[:, None] * e2
    )
    rim[:, 2] = np.maximum(rim[:, 2], camera.near_m)
    centre, major, minor, _ = polygon_ellipse(camera.project(rim))
    if not (np.all(np.isfinite(centre)) and math.isfinite(major) and major > 0):
        return InstrumentEstimate.not_found(), direction
    ellipse = (centre, major, minor, jaw.angle)
    est = InstrumentEstimate.from_ellipse(camera, ellipse, jaw.confidence, jaw.window, jaw.mass)
    return est, direction
