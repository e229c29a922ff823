"""Marker-less tracker of the instrument tip (scenario C)."""

from __future__ import annotations

from typing import Any

import numpy as np

from lapctl.errors import ConfigurationError
from lapctl.vision.color_model import ColorModel, instrument_color_model
from lapctl.vision.detection import find_instrument_tip
from lapctl.vision.estimate import InstrumentEstimate
from lapctl.vision.frames import Window, as_rgb_frame
from lapctl.vision.instrument_geometry import InstrumentGeometry, marker_from_jaw
from lapctl.vision.reference import reference_model
from lapctl.vision.tracker import CamShiftTracker

__all__ = ["InstrumentTipTracker"]


class InstrumentTipTracker(CamShiftTracker):
    """CAMShift tracker of the instrument's grey tip, for scenes without a marker.

    The colour model is the saturation and value of the steel jaw; the black
    shaft is masked out by value. The estimate is the centre and major axis of
    the tip region, or with ``geometry`` the point and size the hidden marker
    would have (:func:`lapctl.vision.instrument_geometry.marker_from_jaw`), the
    environments' ground truth in scenario C.

    Args:
        model: The tip's colour model.
        frame_shape: ``(H, W[, 3])`` of the frames to come.
        window: Initial window.
        geometry: Report marker-equivalent features for this instrument;
            ``None`` reports the tip region itself.
        **options: Keyword arguments of :class:`CamShiftTracker`.

    Example:
        >>> import numpy as np, cv2
        >>> frame = np.full((128, 128, 3), (190, 40, 35), np.uint8)
        >>> _ = cv2.line(frame, (0, 10), (60, 60), (20, 20, 23), 6)
        >>> _ = cv2.line(frame, (60, 60), (75, 72), (190, 196, 204), 6)
        >>> tracker = InstrumentTipTracker.from_reference(frame)
        >>> est = tracker.update(frame)
        >>> est.found, [round(c) for c in est.center]
        (True, [68, 66])
    """

    def __init__(
        self,
        model: ColorModel,
        frame_shape: tuple[int, ...],
        window: Window | None = None,
        *,
        geometry: InstrumentGeometry | None = None,
        **options: Any,
    ) -> None:
        super().__init__(model, frame_shape, window, **options)
        if geometry is not None and not isinstance(geometry, InstrumentGeometry):
            raise ConfigurationError(
                f"geometry must be an InstrumentGeometry or None, got {type(geometry).__name__}"
            )
        self._geometry = geometry
        self._direction: np.ndarray | None = None

    def update(self, frame: np.ndarray) -> InstrumentEstimate:
        """Track the tip into ``frame`` (see :meth:`CamShiftTracker.update`)."""
        estimate = super().update(frame)
        if self._geometry is None or not estimate.found:
            return estimate
        estimate, self._direction = marker_from_jaw(
            estimate, frame, self._geometry, self._camera, self._direction
        )
        return estimate

    @classmethod
    def from_reference(
        cls,
        frame: np.ndarray,
        roi: Window | None = None,
        *,
        geometry: InstrumentGeometry | None = None,
        model_options: dict[str, Any] | None = None,
        **tracker_options: Any,
    ) -> InstrumentTipTracker:
        """Learn the tip's colour model from ``frame`` and start tracking there.

        Args:
            frame: uint8 RGB reference frame showing the instrument tip.
            roi: Window ``(x, y, w, h)`` around the tip; ``None`` finds it with
                :func:`lapctl.vision.find_instrument_tip`.
            geometry: See the class docstring.
            model_options: Keyword arguments of :func:`lapctl.vision.instrument_color_model`.
            **tracker_options: Keyword arguments of :class:`CamShiftTracker`.

        Returns:
            The tracker, its window on the tip.

        Raises:
            VisionError: On a bad frame or region, or when no tip is found.
            ConfigurationError: On an invalid tracker option.
        """
        frame = as_rgb_frame(frame)
        try:
            window, model = reference_model(
                frame,
                roi,
                find_instrument_tip,
                instrument_color_model,
                model_options,
                "instrument tip",
            )
            return cls(model, frame.shape, window, geometry=geometry, **tracker_options)
        except TypeError as exc:  # an unknown keyword option
            raise ConfigurationError(f"invalid InstrumentTipTracker option: {exc}") from exc
