"""Marker-less tracker of the instrument tip (scenario C)."""

from __future__ import annotations

from typing import Any

import numpy as np

from lapctl.errors import ConfigurationError
from lapctl.vision.color_model import ColorModel, instrument_color_model
from lapctl.vision.detection import find_instrument_tip
from lapctl.vision.estimate import InstrumentEstimate
from lapctl.vision.frames import Window
from lapctl.vision.instrument_geometry import InstrumentGeometry, marker_from_jaw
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
            ``None`` reports the tip region itself. ``from_reference``
            (:meth:`~lapctl.vision.CamShiftTracker.from_reference`) takes it too,
            with :func:`lapctl.vision.find_instrument_tip` and
            :func:`lapctl.vision.instrument_color_model`.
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

    _target = "instrument tip"
    _find = staticmethod(find_instrument_tip)
    _factory = staticmethod(instrument_color_model)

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
