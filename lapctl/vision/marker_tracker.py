"""Tracker of the coloured marker on the instrument shaft (scenarios A and B)."""

from __future__ import annotations

from typing import Any

import numpy as np

from lapctl.errors import ConfigurationError
from lapctl.vision.color_model import marker_color_model
from lapctl.vision.detection import find_marker
from lapctl.vision.frames import Window, as_rgb_frame
from lapctl.vision.reference import reference_model
from lapctl.vision.tracker import CamShiftTracker

__all__ = ["MarkerTracker"]


class MarkerTracker(CamShiftTracker):
    """CAMShift tracker of the circular marker, the paper's Sect. 4 pipeline.

    The marker's colour model is learnt once from a reference frame; the
    ellipse's major axis is the disc's diameter whatever its tilt, so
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

    @classmethod
    def from_reference(
        cls,
        frame: np.ndarray,
        roi: Window | None = None,
        *,
        model_options: dict[str, Any] | None = None,
        **tracker_options: Any,
    ) -> MarkerTracker:
        """Learn the marker's colour model from ``frame`` and start tracking there.

        Args:
            frame: uint8 RGB reference frame showing the marker.
            roi: Window ``(x, y, w, h)`` around the marker; ``None`` finds it
                with :func:`lapctl.vision.find_marker`.
            model_options: Keyword arguments of :func:`lapctl.vision.marker_color_model`.
            **tracker_options: Keyword arguments of :class:`CamShiftTracker`.

        Returns:
            The tracker, its window on the marker.

        Raises:
            VisionError: On a bad frame or region, or when no marker is found.
            ConfigurationError: On an invalid tracker option.
        """
        frame = as_rgb_frame(frame)
        try:
            window, model = reference_model(
                frame, roi, find_marker, marker_color_model, model_options, "marker"
            )
            return cls(model, frame.shape, window, **tracker_options)
        except TypeError as exc:  # an unknown keyword option
            raise ConfigurationError(f"invalid MarkerTracker option: {exc}") from exc
