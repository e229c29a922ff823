"""Automatic pre-operative detection of the marker and the instrument tip.

Used by ``from_reference(frame, roi=None)`` to find the region that the colour
model is learnt from.
"""

from __future__ import annotations

from typing import NamedTuple

import cv2
import numpy as np

from lapctl._validation import check_int
from lapctl.errors import VisionError
from lapctl.vision.frames import Window, as_rgb_frame

__all__ = ["find_marker", "find_instrument_tip", "find_instrument_tips", "TipRegion"]


def _blobs(
    mask: np.ndarray, min_area_px: int, prefer: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``mask``'s blobs: ``(labels, stats, areas, keep)``, ``keep`` those that count.

    A blob counts with at least ``min_area_px`` pixels and, with ``prefer`` (a
    mask), only if it touches it (within 2 px), when any large-enough blob does.
    """
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    areas = stats[1:, cv2.CC_STAT_AREA]
    keep = areas >= min_area_px
    if prefer is not None and prefer.any():
        near = cv2.dilate(prefer.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        touching = np.bincount(labels[near].ravel(), minlength=n)[1:] > 0
        if np.any(touching & keep):
            keep &= touching
    return labels, stats, areas, keep


def largest_blob(mask: np.ndarray, min_area_px: int, prefer: np.ndarray | None) -> Window | None:
    """The bounding window of the largest blob of ``mask`` of at least ``min_area_px`` pixels.

    With ``prefer`` (a mask), only the blobs that touch it (within 2 px) count,
    if any of them is large enough. ``None`` when no blob is.
    """
    _, stats, areas, keep = _blobs(mask, min_area_px, prefer)
    if not keep.any():
        return None
    best = 1 + int(np.argmax(np.where(keep, areas, -1)))
    x, y, w, h = (int(v) for v in stats[best, :4])
    return (x, y, w, h)


def dark_mask(rgb: np.ndarray, dark_value: int = 70) -> np.ndarray:
    """Near-black pixels (the shaft): judged by value and low chroma, as their saturation is noise."""
    c = rgb.astype(np.int16)
    value = c.max(axis=2)
    return (value <= dark_value) & (value - c.min(axis=2) <= 25)


def find_marker(
    frame: np.ndarray,
    *,
    min_saturation: int = 60,
    min_value: int = 40,
    min_hue_distance: int = 25,
    min_area_px: int = 4,
) -> Window:
    """Find the coloured marker: the largest blob whose hue differs from the background's.

    Args:
        frame: uint8 RGB frame.
        min_saturation: Saturation (0..255) below which a pixel has no reliable hue.
        min_value: Value (0..255) below which a pixel has no reliable hue.
        min_hue_distance: Smallest circular hue distance (OpenCV units, 0..90)
            from the dominant hue for a marker pixel.
        min_area_px: Smallest marker area (px).

    Returns:
        The marker's bounding window ``(x, y, w, h)``.

    Raises:
        VisionError: On a bad frame, or when no such blob exists.

    Example:
        >>> import numpy as np, cv2
        >>> frame = np.full((64, 64, 3), (200, 30, 30), np.uint8)
        >>> _ = cv2.circle(frame, (40, 20), 5, (13, 217, 64), -1)
        >>> find_marker(frame)
        (35, 15, 11, 11)
    """
    frame = as_rgb_frame(frame)
    hsv = cv2.cvtColor(frame, cv2.COLOR_RGB2HSV)
    hue = hsv[..., 0].astype(np.int16)
    chroma = (hsv[..., 1] >= min_saturation) & (hsv[..., 2] >= min_value)
    if not chroma.any():
        raise VisionError("no saturated pixel in the frame: cannot find a coloured marker")
    counts = np.bincount(hue[chroma].ravel(), minlength=180).astype(np.float64)
    counts = counts + np.roll(counts, 1) + np.roll(counts, -1)
    dominant = int(np.argmax(counts))
    d = np.abs(hue - dominant)
    d = np.minimum(d, 180 - d)
    window = largest_blob(chroma & (d >= min_hue_distance), min_area_px, None)
    if window is None:
        raise VisionError(
            "no marker found: no blob of a hue different from the background; pass roi"
        )
    return window


def find_instrument_tip(
    frame: np.ndarray,
    *,
    max_saturation: int = 70,
    min_value: int = 90,
    dark_value: int = 70,
    min_area_px: int = 4,
) -> Window:
    """Find the instrument's grey tip: the largest bright achromatic blob next to the dark shaft.

    Args:
        frame: uint8 RGB frame.
        max_saturation: Largest saturation (0..255) of an instrument pixel.
        min_value: Smallest value (0..255) of a tip (steel) pixel.
        dark_value: Largest value of a shaft (black) pixel.
        min_area_px: Smallest tip area (px).

    Returns:
        The tip's bounding window ``(x, y, w, h)``.

    Raises:
        VisionError: On a bad frame, or when no grey blob exists.

    Example:
        >>> import numpy as np, cv2
        >>> frame = np.full((64, 64, 3), (200, 30, 30), np.uint8)
        >>> _ = cv2.line(frame, (0, 0), (30, 30), (20, 20, 23), 4)
        >>> _ = cv2.line(frame, (30, 30), (38, 38), (190, 196, 204), 4)
        >>> x, y, w, h = find_instrument_tip(frame); 28 <= x <= 31 and w < 15
        True
    """
    frame = as_rgb_frame(frame)
    window = largest_blob(
        tip_mask(frame, max_saturation, min_value), min_area_px, dark_mask(frame, dark_value)
    )
    if window is None:
        raise VisionError("no instrument tip found: no bright grey blob in the frame; pass roi")
    return window


def tip_mask(rgb: np.ndarray, max_saturation: int = 70, min_value: int = 90) -> np.ndarray:
    """Bright achromatic pixels (the steel tip), as :func:`find_instrument_tip` sees them."""
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    return (hsv[..., 1] <= max_saturation) & (hsv[..., 2] >= min_value)


class TipRegion(NamedTuple):
    """One grey tip blob of :func:`find_instrument_tips`."""

    window: Window  #: bounding window ``(x, y, w, h)`` (px)
    mask: np.ndarray  #: ``(H, W)`` bool, the blob's pixels
    area_px: int  #: the blob's pixel count


def find_instrument_tips(
    frame: np.ndarray,
    *,
    max_count: int = 4,
    max_saturation: int = 70,
    min_value: int = 90,
    dark_value: int = 70,
    min_area_px: int = 4,
) -> tuple[TipRegion, ...]:
    """Every grey tip blob of ``frame``, largest first (several instruments in view).

    The blobs :func:`find_instrument_tip` chooses among: of at least
    ``min_area_px`` pixels and, when any such blob touches the dark shaft
    (within 2 px), only those that do. Its options are this function's.

    Args:
        frame: uint8 RGB frame.
        max_count: Most blobs returned (>= 1).
        max_saturation: As :func:`find_instrument_tip`.
        min_value: As :func:`find_instrument_tip`.
        dark_value: As :func:`find_instrument_tip`.
        min_area_px: As :func:`find_instrument_tip`.

    Returns:
        Up to ``max_count`` :class:`TipRegion`, largest first; empty when no
        blob is large enough.

    Raises:
        VisionError: On a bad frame or ``max_count``.

    Example:
        >>> frame = np.full((64, 64, 3), (200, 30, 30), np.uint8)
        >>> for (x0, y0), (x1, y1) in (((0, 0), (20, 20)), ((63, 10), (45, 30))):
        ...     _ = cv2.line(frame, (x0, y0), (x1, y1), (20, 20, 23), 4)
        >>> _ = cv2.line(frame, (20, 20), (28, 28), (190, 196, 204), 4)
        >>> _ = cv2.line(frame, (45, 30), (40, 36), (190, 196, 204), 4)
        >>> [r.window[:2] for r in find_instrument_tips(frame)]
        [(18, 18), (38, 28)]
    """
    max_count = check_int(max_count, "max_count", 1, error=VisionError)
    frame = as_rgb_frame(frame)
    mask = tip_mask(frame, max_saturation, min_value)
    # largest_blob's rule: the blobs next to the shaft, if any
    labels, stats, areas, keep = _blobs(mask, min_area_px, dark_mask(frame, dark_value))
    order = [int(i) for i in np.argsort(-areas, kind="stable") if keep[i]][:max_count]
    return tuple(
        TipRegion(
            tuple(int(v) for v in stats[1 + i, :4]),  # type: ignore[arg-type]
            labels == 1 + i,
            int(areas[i]),
        )
        for i in order
    )
