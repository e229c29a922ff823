"""Colour models: ratio histograms over HSV channels learnt from a reference region.

:func:`marker_color_model` models the marker's hue and saturation,
:func:`instrument_color_model` the steel jaw's saturation and value
(``docs/concepts/vision.rst`` explains the ratio histogram and its smoothing).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from lapctl._validation import check_int, is_integer
from lapctl.errors import VisionError
from lapctl.vision.frames import Window, as_rgb_frame, as_window

__all__ = [
    "ColorModel",
    "marker_color_model",
    "instrument_color_model",
    "HSV_RANGES",
]

#: OpenCV's histogram range of each 8-bit HSV channel (hue 0..179, saturation and value 0..255).
HSV_RANGES = {0: (0.0, 180.0), 1: (0.0, 256.0), 2: (0.0, 256.0)}
#: Bins whose ratio is below this fraction of the largest are zeroed.
_MIN_RATIO = 0.1
#: Largest HSV values of OpenCV's 8-bit conversion (hue is halved to 0..179).
_MASK_UPPER = (180, 255, 255)


@dataclass(frozen=True, eq=False)
class ColorModel:
    """A back-projectable HSV histogram.

    Attributes:
        histogram: float32 histogram with one axis per channel, values in [0, 255].
            (OpenCV's Python binding cannot back-project 3-D histograms: it
            reads a 3-D array as a multi-channel 2-D one.)
        channels: HSV channel indices (0 = hue, 1 = saturation, 2 = value).
        mask_low: Lower HSV bounds of the pixels that built the model.
        mask_high: Upper HSV bounds of the pixels that built the model.
    """

    histogram: np.ndarray
    channels: tuple[int, ...]
    mask_low: tuple[int, int, int] = (0, 0, 0)
    mask_high: tuple[int, int, int] = (180, 255, 255)
    _ranges: list[float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        try:
            hist = np.array(self.histogram, dtype=np.float32, copy=True)
            channels = tuple(self.channels)
        except (TypeError, ValueError) as exc:
            raise VisionError(
                f"histogram must be numbers and channels a sequence of HSV indices: {exc}"
            ) from exc
        if any(not is_integer(c) or c not in HSV_RANGES for c in channels):
            raise VisionError(f"channels must be HSV indices 0, 1, 2, got {self.channels!r}")
        if len(set(channels)) != len(channels):
            raise VisionError(f"channels must differ, got {self.channels!r}")
        channels = tuple(int(c) for c in channels)
        for name in ("mask_low", "mask_high"):
            bound = getattr(self, name)
            try:
                values = tuple(bound)
            except TypeError as exc:
                raise VisionError(f"{name} must be three HSV values, got {bound!r}") from exc
            if len(values) != 3 or any(
                not is_integer(v) or not 0 <= v <= u
                for v, u in zip(values, _MASK_UPPER, strict=True)
            ):
                raise VisionError(
                    f"{name} must be three integers within (180, 255, 255), got {bound!r}"
                )
            object.__setattr__(self, name, tuple(int(v) for v in values))
        if hist.ndim != len(channels) or not 1 <= hist.ndim <= 2:
            raise VisionError(
                f"histogram has {hist.ndim} axes but {len(channels)} channels were given"
            )
        if hist.size == 0:  # OpenCV's assertion at the first back-projection
            raise VisionError(f"histogram must have at least one bin, got shape {hist.shape}")
        if not np.all(np.isfinite(hist)) or np.any(hist < 0):
            raise VisionError("histogram must be finite and non-negative")
        hist.setflags(write=False)
        object.__setattr__(self, "histogram", hist)
        object.__setattr__(self, "channels", channels)
        object.__setattr__(self, "_ranges", _ranges_of(channels))

    def backproject_hsv(self, hsv: np.ndarray) -> np.ndarray:
        """Back-project the model into an HSV image (uint8, as OpenCV converts it).

        Args:
            hsv: ``(h, w, 3)`` uint8 HSV image (hue 0..179).

        Returns:
            ``(h, w)`` uint8 probability map (255 = surely the object).

        Raises:
            VisionError: When OpenCV rejects the input.
        """
        try:
            prob = cv2.calcBackProject([hsv], list(self.channels), self.histogram, self._ranges, 1)
            if 2 not in self.channels and self.mask_low[2] > 0:
                value = cv2.extractChannel(hsv, 2)
                _, bright = cv2.threshold(value, self.mask_low[2] - 1, 255, cv2.THRESH_BINARY)
                prob = cv2.bitwise_and(prob, bright)
            return prob
        except cv2.error as exc:
            raise VisionError(f"back-projection failed: {exc.msg.strip()}") from exc


def _ranges_of(channels: tuple[int, ...]) -> list[float]:
    return [bound for c in channels for bound in HSV_RANGES[c]]


def _smooth(
    hist: np.ndarray, channels: tuple[int, ...], extra: dict[int, int] | None = None
) -> np.ndarray:
    """One [1/4, 1/2, 1/4] pass per axis, plus ``extra[channel]`` more along that channel."""
    out = hist.astype(np.float64)
    passes = [(axis, ch) for axis, ch in enumerate(channels)]
    for axis, ch in enumerate(channels):
        passes.extend([(axis, ch)] * (extra or {}).get(ch, 0))
    for axis, ch in passes:
        if out.shape[axis] < 3:
            continue
        if ch == 0:  # hue wraps around
            prev, nxt = np.roll(out, 1, axis), np.roll(out, -1, axis)
        else:
            pad = [(0, 0)] * out.ndim
            pad[axis] = (1, 1)
            padded = np.pad(out, pad, mode="edge")
            n = out.shape[axis]
            prev = np.take(padded, np.arange(0, n), axis=axis)
            nxt = np.take(padded, np.arange(2, n + 2), axis=axis)
        out = 0.25 * prev + 0.5 * out + 0.25 * nxt
    return out


def _ratio_model(
    frame: np.ndarray,
    roi: Window,
    channels: tuple[int, ...],
    bins: tuple[int, ...],
    low: tuple[int, int, int],
    high: tuple[int, int, int],
    extra_smoothing: dict[int, int] | None = None,
) -> ColorModel:
    frame = as_rgb_frame(frame)
    roi = as_window(roi, frame.shape, clip=False)
    try:
        hsv = cv2.cvtColor(frame, cv2.COLOR_RGB2HSV)
        mask = cv2.inRange(hsv, np.array(low, np.uint8), np.array(high, np.uint8))
        x, y, w, h = roi
        ranges = _ranges_of(channels)
        roi_mask = np.zeros_like(mask)
        roi_mask[y : y + h, x : x + w] = mask[y : y + h, x : x + w]
        obj = cv2.calcHist([hsv], list(channels), roi_mask, list(bins), ranges)
        allh = cv2.calcHist([hsv], list(channels), None, list(bins), ranges)
    except cv2.error as exc:
        raise VisionError(f"could not build the colour model: {exc.msg.strip()}") from exc
    if float(obj.sum()) <= 0.0:
        raise VisionError(
            f"no pixel of the region {roi} has the model's colours "
            f"(HSV between {low} and {high}); choose another region"
        )
    ratio = _smooth(obj, channels, extra_smoothing) / (
        _smooth(allh, channels, extra_smoothing) + 1.0
    )
    peak = float(ratio.max())
    ratio[ratio < _MIN_RATIO * peak] = 0.0  # colours mostly seen outside the region
    hist = (ratio * (255.0 / peak)).astype(np.float32)
    return ColorModel(hist, channels, low, high)


def marker_color_model(
    frame: np.ndarray,
    roi: Window,
    *,
    hue_bins: int = 30,
    saturation_bins: int = 16,
    min_saturation: int = 60,
    min_value: int = 40,
) -> ColorModel:
    """Hue–saturation model of a coloured marker inside ``roi``.

    Args:
        frame: uint8 RGB reference frame.
        roi: Window ``(x, y, w, h)`` around the marker.
        hue_bins: Hue bins over OpenCV's 0..180.
        saturation_bins: Saturation bins.
        min_saturation: Pixels less saturated than this (0..255) are ignored.
        min_value: Pixels darker than this (0..255) are ignored.

    Raises:
        VisionError: On a bad frame, a region not wholly inside the frame, or
            when no pixel of the region passes the saturation/value mask.

    Example:
        >>> import numpy as np
        >>> frame = np.zeros((32, 32, 3), np.uint8); frame[..., 0] = 200
        >>> frame[10:20, 10:20] = (13, 217, 64)
        >>> model = marker_color_model(frame, (10, 10, 10, 10))
        >>> model.histogram.shape, model.channels
        ((30, 16), (0, 1))
    """
    bins = (_int(hue_bins, "hue_bins", 1, 256), _int(saturation_bins, "saturation_bins", 1, 256))
    low = (0, _int(min_saturation, "min_saturation"), _int(min_value, "min_value"))
    return _ratio_model(frame, roi, (0, 1), bins, low, (180, 255, 255))


def instrument_color_model(
    frame: np.ndarray,
    roi: Window,
    *,
    saturation_bins: int = 16,
    value_bins: int = 16,
    max_saturation: int = 70,
    min_value: int = 90,
    value_spread: int = 4,
) -> ColorModel:
    """Saturation–value model of the instrument's grey (steel) tip inside ``roi``.

    Args:
        frame: uint8 RGB reference frame.
        roi: Window ``(x, y, w, h)`` around the instrument tip.
        saturation_bins: Saturation bins.
        value_bins: Value bins.
        max_saturation: Pixels more saturated than this (tissue) are ignored.
        min_value: Pixels darker than this (the black shaft, shadows) are ignored.
        value_spread: Extra [1/4, 1/2, 1/4] smoothing passes along value, for
            both the region's and the frame's histograms (steel's brightness
            follows the viewing angle: ``docs/concepts/vision.rst``).

    Raises:
        VisionError: On a bad frame, a region not wholly inside the frame, or
            when no pixel of the region is grey and bright enough.

    Example:
        >>> import numpy as np
        >>> frame = np.zeros((32, 32, 3), np.uint8); frame[..., 0] = 200
        >>> frame[10:20, 12:16] = (190, 196, 204)
        >>> instrument_color_model(frame, (12, 10, 4, 10)).channels
        (1, 2)
    """
    bins = (
        _int(saturation_bins, "saturation_bins", 1, 256),
        _int(value_bins, "value_bins", 1, 256),
    )
    low = (0, 0, _int(min_value, "min_value"))
    high = (180, _int(max_saturation, "max_saturation"), 255)
    spread = {2: _int(value_spread, "value_spread", 0, 64)}
    return _ratio_model(frame, roi, (1, 2), bins, low, high, spread)


def _int(value: int, name: str, low: int = 0, high: int = 255) -> int:
    """check_int with this module's defaults: a byte value, a VisionError."""
    return check_int(value, name, low, high, VisionError)
