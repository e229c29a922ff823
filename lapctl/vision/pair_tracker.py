"""Two instruments, two colour models: a tracker per marker colour and the pair's estimate.

Instrument 0 (``"left"``) carries the green marker of one instrument
(:data:`lapctl.vision.synthetic.MARKER_RGB`), instrument 1 (``"right"``) the
blue one (:data:`lapctl.vision.synthetic.PAIR_MARKER_RGB`, the simulator's
``PAIR_MARKER_RGBA``). Each marker is found by its hue
(:func:`find_marker_of_color`), its own colour model learnt there
(:class:`~lapctl.vision.MarkerTracker`) and tracked on its own; a marker not
in view is "not found" and sought again on every frame, so one lost
instrument never stops the other's track.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from lapctl._validation import check_keywords, is_integer
from lapctl.errors import ConfigurationError, LapctlError, VisionError
from lapctl.vision.color_model import ColorModel, marker_color_model
from lapctl.vision.detection import largest_blob
from lapctl.vision.estimate import InstrumentEstimate
from lapctl.vision.frames import Window, as_rgb_frame
from lapctl.vision.marker_tracker import MarkerTracker
from lapctl.vision.pair_estimate import PairEstimate
from lapctl.vision.reference import reference_model
from lapctl.vision.synthetic import MARKER_RGB, PAIR_MARKER_RGB
from lapctl.vision.tracker import CamShiftTracker

__all__ = [
    "PAIR_COLORS",
    "PairMarkerTracker",
    "find_marker_of_color",
]

#: The markers' colours (uint8 RGB), in the order of :data:`lapctl.task.INSTRUMENT_NAMES`.
PAIR_COLORS: tuple[tuple[int, int, int], tuple[int, int, int]] = (MARKER_RGB, PAIR_MARKER_RGB)


def _rgb(value: Any, name: str, error: type[LapctlError]) -> tuple[int, int, int]:
    """``value`` as three Python ints 0..255 (a float, a string or a bool is refused, not cast)."""
    try:
        values = tuple(value) if not isinstance(value, (str, bytes)) else ()
    except TypeError:
        values = ()
    if len(values) != 3 or not all(is_integer(v) and 0 <= v <= 255 for v in values):
        raise error(f"{name} must be three integers 0..255, got {value!r:.60}")
    return (int(values[0]), int(values[1]), int(values[2]))


def find_marker_of_color(
    frame: np.ndarray,
    rgb: tuple[int, int, int],
    *,
    max_hue_distance: int = 12,
    min_saturation: int = 60,
    min_value: int = 40,
    min_area_px: int = 4,
) -> Window:
    """Find the marker of colour ``rgb``: the largest blob of saturated pixels of its hue.

    Args:
        frame: uint8 RGB frame.
        rgb: The marker's colour (uint8 RGB); only its hue is used.
        max_hue_distance: Largest circular hue distance (OpenCV units, 0..90)
            from the marker's hue.
        min_saturation: Saturation (0..255) below which a pixel has no reliable hue.
        min_value: Value (0..255) below which a pixel has no reliable hue.
        min_area_px: Smallest marker area (px).

    Returns:
        The marker's bounding window ``(x, y, w, h)``.

    Raises:
        VisionError: On a bad frame, or when no blob of that hue is in view.

    Example:
        >>> frame = np.full((64, 64, 3), (185, 45, 40), np.uint8)
        >>> _ = cv2.circle(frame, (16, 20), 5, MARKER_RGB, -1)
        >>> _ = cv2.circle(frame, (44, 40), 5, PAIR_MARKER_RGB, -1)
        >>> find_marker_of_color(frame, MARKER_RGB), find_marker_of_color(frame, PAIR_MARKER_RGB)
        ((11, 15, 11, 11), (39, 35, 11, 11))
    """
    frame = as_rgb_frame(frame)
    colour = np.array([[_rgb(rgb, "rgb", VisionError)]], dtype=np.uint8)
    target = int(cv2.cvtColor(colour, cv2.COLOR_RGB2HSV)[0, 0, 0])
    hsv = cv2.cvtColor(frame, cv2.COLOR_RGB2HSV)
    d = np.abs(hsv[..., 0].astype(np.int16) - target)
    d = np.minimum(d, 180 - d)
    mask = (d <= max_hue_distance) & (hsv[..., 1] >= min_saturation) & (hsv[..., 2] >= min_value)
    window = largest_blob(mask, min_area_px, None)
    if window is None:
        raise VisionError(f"no marker of colour {tuple(rgb)} (hue {target}) in the frame")
    return window


class PairMarkerTracker:
    """Track two markers of different colours, each with its own colour model and tracker.

    Each instrument's :class:`~lapctl.vision.MarkerTracker` is built on the
    first frame that shows its marker (:func:`find_marker_of_color`, its colour model learnt in
    that window, as :meth:`MarkerTracker.from_reference` learns it); until then, and
    whenever its tracker loses it, its estimate is
    :meth:`~lapctl.vision.InstrumentEstimate.not_found`.

    Args:
        colors: The two markers' colours (uint8 RGB), left then right.
        **tracker_options: Keyword arguments of :class:`~lapctl.vision.CamShiftTracker`.

    Example:
        >>> frame = np.full((128, 128, 3), (185, 45, 40), np.uint8)
        >>> _ = cv2.circle(frame, (40, 64), 8, MARKER_RGB, -1)
        >>> _ = cv2.circle(frame, (90, 60), 8, PAIR_MARKER_RGB, -1)
        >>> pair = PairMarkerTracker().update(frame)
        >>> [round(c) for c in pair.left.center], [round(c) for c in pair.right.center]
        ([40, 64], [90, 60])
        >>> np.round(pair.features, 2).tolist()
        [0.02, -0.02, 0.39]
    """

    def __init__(
        self,
        colors: tuple[tuple[int, int, int], tuple[int, int, int]] = PAIR_COLORS,
        **tracker_options: Any,
    ) -> None:
        try:
            given = tuple(colors)
        except TypeError as exc:
            raise ConfigurationError(f"colors must be two RGB colours, got {colors!r:.80}") from exc
        if len(given) != 2:
            raise ConfigurationError(f"colors must be two RGB colours 0..255, got {colors!r:.80}")
        pair = tuple(_rgb(c, "each of colors", ConfigurationError) for c in given)
        if pair[0] == pair[1]:
            raise ConfigurationError(f"the two markers need different colours, got {pair[0]} twice")
        check_keywords(CamShiftTracker, tracker_options, "tracker")
        # their values now, not at the first marker found: a tracker of a one-bin model
        # on a nominal frame (explicit option values depend on neither)
        CamShiftTracker(ColorModel(np.ones(1, np.float32), (0,)), (128, 128), **tracker_options)
        self.colors: tuple[tuple[int, ...], ...] = pair
        self._options = dict(tracker_options)
        self._trackers: list[MarkerTracker | None] = [None, None]

    def reset(self) -> None:
        """Drop both trackers; the next frames find the markers again."""
        self._trackers = [None, None]

    def _estimate(self, k: int, frame: np.ndarray) -> InstrumentEstimate:
        tracker = self._trackers[k]
        if tracker is None:
            colour = self.colors[k]
            try:
                # found automatically: a doubtful region warns (as MarkerTracker's own search)
                window, model = reference_model(
                    frame,
                    None,
                    lambda f: find_marker_of_color(f, colour),  # type: ignore[arg-type]
                    marker_color_model,
                    None,
                    "marker",
                )
            except VisionError:
                return InstrumentEstimate.not_found()
            try:
                tracker = MarkerTracker(model, frame.shape, window, **self._options)
            except TypeError as exc:
                raise ConfigurationError(f"invalid tracker option: {exc}") from exc
            self._trackers[k] = tracker
        return tracker.update(frame)

    def update(self, frame: np.ndarray) -> PairEstimate:
        """Track both markers into ``frame``; a marker not in view reads as not found."""
        frame = as_rgb_frame(frame)
        return PairEstimate(self._estimate(0, frame), self._estimate(1, frame))
