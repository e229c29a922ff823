"""Tracker of the coloured marker on the instrument shaft (scenarios A and B)."""

from __future__ import annotations

from lapctl.vision.color_model import marker_color_model
from lapctl.vision.detection import find_marker
from lapctl.vision.tracker import CamShiftTracker

__all__ = ["MarkerTracker"]


class MarkerTracker(CamShiftTracker):
    """CAMShift tracker of the circular marker, the paper's Sect. 4 pipeline.

    The marker's colour model is learnt once from a reference frame
    (:meth:`~lapctl.vision.CamShiftTracker.from_reference`, with
    :func:`lapctl.vision.find_marker` and :func:`lapctl.vision.marker_color_model`);
    the ellipse's major axis is the disc's diameter whatever its tilt, so
    ``features[2]`` (size) measures distance only.

    Example:
        >>> import numpy as np, cv2
        >>> frame = np.full((128, 128, 3), (190, 40, 35), np.uint8)
        >>> _ = cv2.ellipse(frame, (70, 50), (10, 6), 30, 0, 360, (13, 217, 64), -1)
        >>> tracker = MarkerTracker.from_reference(frame)
        >>> est = tracker.update(frame)
        >>> est.found, [round(c) for c in est.center], round(est.major)
        (True, [70, 50], 21)
    """

    _target = "marker"
    _find = staticmethod(find_marker)
    _factory = staticmethod(marker_color_model)
