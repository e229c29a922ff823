"""From the tracked steel jaw to the point and size the marker would have (scenario C).

Without a marker, :class:`~lapctl.vision.InstrumentTipTracker` tracks the
instrument's grey jaw. The environments' ground truth in scenario C is still
the (hidden) marker's centre and diameter, which lie at a known place on the
instrument: the lapctl grasper (``assets/urdf/instrument.urdf``) has a 20 mm
jaw of 5 mm diameter at its tip and the 12 mm marker disc centred 25 mm
behind the tip. Given those lengths, :func:`marker_from_jaw` maps the jaw's
moment ellipse to a marker-equivalent estimate:

* the jaw's silhouette is close to a rectangle of length ``L`` and width
  ``w``, whose equal-moment ellipse has full axes ``4 L / sqrt(12)`` and
  ``4 w / sqrt(12)``; so ``L = major * sqrt(12) / 4``, ``w = minor * sqrt(12) / 4``;
* the marker centre lies ``(marker_offset - jaw_length / 2)`` behind the jaw
  centre along the jaw's axis; that length projects with the same
  foreshortening as the jaw, so in pixels it is ``L`` times
  ``(marker_offset - jaw_length / 2) / jaw_length``;
* "behind" is the end of the jaw where the black shaft continues: the end
  with more dark achromatic pixels just beyond it;
* the marker's apparent diameter is the jaw's apparent width times
  ``marker_diameter / jaw_diameter`` (a cylinder's width, like a disc's
  diameter, does not shrink with tilt).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lapctl._validation import positive
from lapctl.kinematics.camera import CameraIntrinsics
from lapctl.vision.estimate import InstrumentEstimate

__all__ = ["InstrumentGeometry", "marker_from_jaw"]

_RECT = math.sqrt(12.0) / 4.0


@dataclass(frozen=True)
class InstrumentGeometry:
    """Lengths of the instrument's tip (defaults: the lapctl grasper's URDF).

    Args:
        jaw_length_m: Length of the steel jaw.
        jaw_diameter_m: Diameter of the jaw (and shaft).
        marker_offset_m: Distance from the tool tip to the marker centre.
        marker_diameter_m: Marker disc diameter.

    Raises:
        ConfigurationError: When a length is not a finite number > 0.
    """

    jaw_length_m: float = 0.02
    jaw_diameter_m: float = 0.005
    marker_offset_m: float = 0.025
    marker_diameter_m: float = 0.012

    def __post_init__(self) -> None:
        for name in ("jaw_length_m", "jaw_diameter_m", "marker_offset_m", "marker_diameter_m"):
            object.__setattr__(self, name, positive(getattr(self, name), name))


def _darkness(frame: np.ndarray, u: float, v: float, r: int) -> float:
    h, w = frame.shape[:2]
    x0, x1 = max(0, int(u) - r), min(w, int(u) + r + 1)
    y0, y1 = max(0, int(v) - r), min(h, int(v) + r + 1)
    if x1 <= x0 or y1 <= y0:
        return 0.0
    patch = frame[y0:y1, x0:x1].astype(np.int16)
    value = patch.max(axis=2)
    chroma = value - patch.min(axis=2)
    return float(np.mean((value <= 70) & (chroma <= 25)))


def marker_from_jaw(
    jaw: InstrumentEstimate,
    frame: np.ndarray,
    geometry: InstrumentGeometry,
    camera: CameraIntrinsics,
    previous_direction: np.ndarray | None = None,
) -> tuple[InstrumentEstimate, np.ndarray]:
    """Marker-equivalent estimate from a jaw estimate (see the module docstring).

    Args:
        jaw: The jaw's estimate (found).
        frame: The frame it was measured in (to find the shaft's side).
        geometry: The instrument's lengths.
        camera: Intrinsics of the frame's size.
        previous_direction: Unit vector from the jaw towards the shaft in the
            last frame, used when the shaft's side is ambiguous.

    Returns:
        The marker-equivalent estimate (``minor = major``: the disc's tilt is
        unknown) and the unit vector towards the shaft.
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
    if abs(plus - minus) > 0.1 or previous_direction is None:
        direction = axis if plus >= minus else -axis
    else:
        direction = axis if float(axis @ previous_direction) >= 0 else -axis
    g = geometry
    offset_px = length_px * (g.marker_offset_m - 0.5 * g.jaw_length_m) / g.jaw_length_m
    center = c + offset_px * direction
    diameter = width_px * g.marker_diameter_m / g.jaw_diameter_m
    xy = camera.pixels_to_features(center)
    features = np.array([xy[0], xy[1], diameter / camera.width])
    estimate = InstrumentEstimate(
        True,
        center,
        diameter,
        diameter,
        jaw.angle,
        jaw.confidence,
        features,
        jaw.window,
        jaw.mass,
    )
    return estimate, direction
