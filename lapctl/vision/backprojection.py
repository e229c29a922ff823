"""Back-projection of a colour model into a frame, optionally inside a search region."""

from __future__ import annotations

import cv2
import numpy as np

from lapctl.errors import VisionError
from lapctl.vision.color_model import ColorModel
from lapctl.vision.frames import Window, as_rgb_frame, as_window

__all__ = ["backproject", "backproject_region"]


def backproject_region(frame: np.ndarray, model: ColorModel, region: Window) -> np.ndarray:
    """``(h, w)`` uint8 map of ``model`` in ``region`` (clipped) of a validated frame."""
    if not isinstance(model, ColorModel):
        raise VisionError(f"model must be a ColorModel, got {type(model).__name__}")
    x, y, w, h = region
    crop = frame[y : y + h, x : x + w]
    try:
        hsv = cv2.cvtColor(crop, cv2.COLOR_RGB2HSV)
    except cv2.error as exc:
        raise VisionError(f"colour conversion failed: {exc.msg.strip()}") from exc
    return model.backproject_hsv(hsv)


def backproject(frame: np.ndarray, model: ColorModel, region: Window | None = None) -> np.ndarray:
    """Back-project ``model`` into ``frame``: a uint8 probability map of the frame's size.

    Args:
        frame: uint8 RGB frame ``(H, W, 3)``.
        model: The colour model (see :mod:`lapctl.vision.color_model`).
        region: Optional window ``(x, y, w, h)``; outside it the map is 0.

    Returns:
        ``(H, W)`` uint8 map, 255 where the pixel surely has the model's colour.

    Raises:
        VisionError: On a bad frame or region.

    Example:
        >>> import numpy as np
        >>> from lapctl.vision import marker_color_model
        >>> frame = np.zeros((64, 64, 3), np.uint8); frame[..., 0] = 200
        >>> frame[10:20, 10:20] = (13, 217, 64)
        >>> prob = backproject(frame, marker_color_model(frame, (8, 8, 14, 14)))
        >>> int(prob[15, 15]), int(prob[0, 0])
        (255, 0)
    """
    frame = as_rgb_frame(frame)
    full = (0, 0, frame.shape[1], frame.shape[0])
    window = full if region is None else as_window(region, frame.shape, "region")
    out = np.zeros(frame.shape[:2], np.uint8)
    x, y, w, h = window
    out[y : y + h, x : x + w] = backproject_region(frame, model, window)
    return out
