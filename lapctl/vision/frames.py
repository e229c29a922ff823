"""Validation of the frames and windows the vision pipeline accepts.

Frames are uint8 RGB arrays of shape ``(H, W, 3)``, as the environments render
them; windows are OpenCV's ``(x, y, w, h)`` in pixels.

>>> import numpy as np
>>> as_rgb_frame(np.zeros((16, 16, 3), np.uint8)).shape
(16, 16, 3)
>>> as_rgb_frame(np.zeros((16, 16), np.uint8))
Traceback (most recent call last):
    ...
lapctl.errors.VisionError: frame must have shape (H, W, 3) (RGB), got shape (16, 16)
"""

from __future__ import annotations

from typing import Any

import numpy as np

from lapctl.camera import MIN_IMAGE_SIDE
from lapctl.errors import VisionError

__all__ = ["Window", "MIN_FRAME_SIZE", "as_rgb_frame", "as_window", "check_window", "clip_window"]

#: OpenCV window ``(x, y, w, h)`` in pixels.
Window = tuple[int, int, int, int]

#: Smallest accepted frame side (px): the camera model's smallest image side.
MIN_FRAME_SIZE = MIN_IMAGE_SIDE


def as_rgb_frame(frame: Any, name: str = "frame") -> np.ndarray:
    """Check that ``frame`` is a uint8 RGB image and return it C-contiguous.

    The returned array is ``frame`` itself when it is already contiguous; the
    pipeline never writes to it.

    Args:
        frame: Candidate image, ``(H, W, 3)`` uint8, ``H, W >= 8``.
        name: Name used in error messages.

    Returns:
        The frame as a C-contiguous uint8 array.

    Raises:
        VisionError: When ``frame`` is not a numpy array, not uint8, not
            ``(H, W, 3)`` or smaller than 8×8 pixels.
    """
    if not isinstance(frame, np.ndarray):
        raise VisionError(
            f"{name} must be a numpy array of dtype uint8 and shape (H, W, 3), "
            f"got {type(frame).__name__}"
        )
    if frame.dtype != np.uint8:
        raise VisionError(f"{name} must have dtype uint8 (RGB 0..255), got {frame.dtype}")
    if frame.ndim != 3 or frame.shape[2] != 3:
        raise VisionError(f"{name} must have shape (H, W, 3) (RGB), got shape {frame.shape}")
    if frame.shape[0] < MIN_FRAME_SIZE or frame.shape[1] < MIN_FRAME_SIZE:
        raise VisionError(
            f"{name} must be at least {MIN_FRAME_SIZE}x{MIN_FRAME_SIZE} pixels, "
            f"got {frame.shape[1]}x{frame.shape[0]}"
        )
    return np.ascontiguousarray(frame)


def check_window(roi: Any, name: str = "roi") -> Window:
    """``roi`` as a window ``(x, y, w, h)`` of 4 Python ints with ``w, h >= 1``, else VisionError.

    Example:
        >>> check_window([np.int64(2), 3, 4, 5])
        (2, 3, 4, 5)
    """
    bad = f"{name} must be a window (x, y, w, h) of 4 integers, got {roi!r:.60}"
    if isinstance(roi, (str, bytes)):
        raise VisionError(bad)
    try:
        values = list(roi)
    except TypeError as exc:
        raise VisionError(bad) from exc
    if len(values) != 4 or any(
        isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)) for v in values
    ):
        raise VisionError(bad)
    x, y, w, h = (int(v) for v in values)
    if w < 1 or h < 1:
        raise VisionError(f"{name} must have width and height >= 1, got {roi!r:.60}")
    return (x, y, w, h)


def as_window(roi: Any, shape: tuple[int, ...], name: str = "roi", *, clip: bool = True) -> Window:
    """Check an OpenCV window ``(x, y, w, h)`` and clip it to an image of ``shape``.

    Args:
        roi: Four integers ``(x, y, w, h)`` with ``w, h >= 1``.
        shape: Shape of the image the window lies in (``H, W, ...``).
        name: Name used in error messages.
        clip: Clip a window that is partly outside the image; ``False`` refuses
            it instead (a reference region must lie inside the frame).

    Returns:
        The window clipped to the image, as a tuple of Python ints.

    Raises:
        VisionError: When ``roi`` is not four integers, has a non-positive width
            or height, does not overlap the image, or (``clip=False``) is not
            wholly inside it.

    Example:
        >>> as_window((-2, 3, 10, 4), (16, 16, 3))
        (0, 3, 8, 4)
        >>> as_window((-2, 3, 10, 4), (16, 16, 3), clip=False)
        Traceback (most recent call last):
            ...
        lapctl.errors.VisionError: roi (-2, 3, 10, 4) is partly outside the 16x16 image (x 0..15, y 0..15): it would be clipped to (0, 3, 8, 4); give a window inside the image
    """
    x, y, w, h = ints = check_window(roi, name)
    clipped = clip_window((x, y, w, h), shape)
    if clipped is None:
        raise VisionError(f"{name} {tuple(ints)} does not overlap the {shape[1]}x{shape[0]} image")
    if not clip and clipped != (x, y, w, h):
        raise VisionError(
            f"{name} {tuple(ints)} is partly outside the {shape[1]}x{shape[0]} image "
            f"(x 0..{int(shape[1]) - 1}, y 0..{int(shape[0]) - 1}): it would be clipped to "
            f"{clipped}; give a window inside the image"
        )
    return clipped


def clip_window(window: Window, shape: tuple[int, ...]) -> Window | None:
    """Clip ``window`` to an image of ``shape``; ``None`` when nothing is left.

    Example:
        >>> clip_window((10, 10, 20, 20), (16, 16))
        (10, 10, 6, 6)
        >>> clip_window((20, 0, 4, 4), (16, 16)) is None
        True
    """
    x, y, w, h = window
    x0, y0 = max(0, x), max(0, y)
    x1, y1 = min(int(shape[1]), x + w), min(int(shape[0]), y + h)
    if x1 <= x0 or y1 <= y0:
        return None
    return (x0, y0, x1 - x0, y1 - y0)
