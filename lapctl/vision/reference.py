"""Checks of the reference region a colour model is learnt from.

:func:`region_contrast` counts the frame's pixels that back-project above one
half (*hits*); :func:`check_reference_region` accepts a region when
``coverage <= MAX_COVERAGE``, ``hits >= MIN_HITS``, ``fill >= MIN_FILL`` and
``spill <= MAX_SPILL`` (the measurements behind these thresholds:
``docs/concepts/vision.rst``, "Reference regions").
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any, NamedTuple

import cv2
import numpy as np

from lapctl.errors import LapctlWarning, VisionError
from lapctl.vision.backprojection import backproject_region
from lapctl.vision.color_model import HSV_RANGES, ColorModel
from lapctl.vision.frames import Window, as_rgb_frame, as_window

__all__ = [
    "PROBABILITY_THRESHOLD",
    "MAX_COVERAGE",
    "MIN_HITS",
    "MIN_FILL",
    "MAX_SPILL",
    "RegionContrast",
    "region_contrast",
    "check_reference_region",
    "reference_model",
]

#: Largest fraction of the frame above one half (the docs page gives the measurements).
MAX_COVERAGE = 0.5
#: Fewest hits in the region: the smallest marker :func:`lapctl.vision.find_marker` accepts.
MIN_HITS = 4
#: Smallest fill.
MIN_FILL = 0.05
#: Largest spill: room for a second object of the target's colour about the region's size.
MAX_SPILL = 2.0
#: Probability (0..255) above which a pixel counts as the target (as in the global search).
PROBABILITY_THRESHOLD = 127


class RegionContrast(NamedTuple):
    """How well a colour model separates its reference region from the rest of the frame.

    Attributes:
        inside: Mean back-projected probability (0..1) inside the region.
        outside: Mean back-projected probability (0..1) outside the region.
        hits: Pixels of the region above one half.
        fill: ``hits`` over the region's area.
        spill: Pixels outside the region above one half, over the region's area.
        coverage: Fraction of the frame's pixels above one half.
        peak: The model's strongest bin, as ``(channel, value)`` pairs at the bin's
            centre (hue in OpenCV's 0..179, saturation and value in 0..255).
    """

    inside: float
    outside: float
    hits: int
    fill: float
    spill: float
    coverage: float
    peak: tuple[tuple[str, int], ...]


_NAMES = {0: "hue", 1: "saturation", 2: "value"}


def region_contrast(frame: np.ndarray, model: ColorModel, roi: Window) -> RegionContrast:
    """Measure the contrast of ``model`` between ``roi`` and the rest of ``frame``.

    Args:
        frame: uint8 RGB frame the model was learnt from.
        model: The colour model.
        roi: Window ``(x, y, w, h)`` inside the frame.

    Raises:
        VisionError: On a bad frame or model, or a window not inside the frame.

    Example:
        >>> import numpy as np
        >>> from lapctl.vision import marker_color_model
        >>> frame = np.full((64, 64, 3), (200, 30, 30), np.uint8)
        >>> frame[10:20, 10:20] = (13, 217, 64)
        >>> c = region_contrast(frame, marker_color_model(frame, (8, 8, 14, 14)), (8, 8, 14, 14))
        >>> c.hits, round(c.fill, 2), c.spill, round(c.coverage, 3)
        (100, 0.51, 0.0, 0.024)
    """
    frame = as_rgb_frame(frame)
    x, y, w, h = as_window(roi, frame.shape, clip=False)
    height, width = frame.shape[:2]
    prob = backproject_region(frame, model, (0, 0, width, height))
    _, above = cv2.threshold(prob, PROBABILITY_THRESHOLD, 1, cv2.THRESH_BINARY)
    area = w * h
    total_mass = float(prob.sum())
    in_mass = float(prob[y : y + h, x : x + w].sum())
    rest = height * width - area
    inside = in_mass / (255.0 * area)
    hits, total_hits = int(above[y : y + h, x : x + w].sum()), int(above.sum())
    outside = (total_mass - in_mass) / (255.0 * rest) if rest > 0 else 0.0
    hist = model.histogram
    index = np.unravel_index(int(np.argmax(hist)), hist.shape)
    peak = tuple(
        (_NAMES[c], int((i + 0.5) * HSV_RANGES[c][1] / hist.shape[axis]))
        for axis, (c, i) in enumerate(zip(model.channels, index, strict=True))
    )
    return RegionContrast(
        inside=inside,
        outside=outside,
        hits=hits,
        fill=hits / area,
        spill=(total_hits - hits) / area,
        coverage=total_hits / (height * width),
        peak=peak,
    )


def check_reference_region(
    frame: np.ndarray, model: ColorModel, roi: Window, target: str = "target"
) -> RegionContrast:
    """Refuse a reference region whose colour model does not single out a target.

    Args:
        frame: uint8 RGB frame the model was learnt from.
        model: The colour model learnt from ``roi``.
        roi: Window ``(x, y, w, h)`` inside the frame.
        target: What the region should hold, for the error message ("marker", ...).

    Returns:
        The measurements (:func:`region_contrast`) of an accepted region.

    Raises:
        VisionError: When the model fails one of the module's tests; the
            message gives the measurements.
    """
    c = region_contrast(frame, model, roi)
    if c.coverage > MAX_COVERAGE:
        why = (
            f"it back-projects onto {100.0 * c.coverage:.1f} % of the frame "
            f"(at most {100.0 * MAX_COVERAGE:g} % for a target): the region is background"
        )
    elif c.hits < MIN_HITS or c.fill < MIN_FILL:
        why = (
            f"only {c.hits} of the region's {roi[2] * roi[3]} pixels back-project above one "
            f"half (at least {MIN_HITS} and {100.0 * MIN_FILL:g} % for a target)"
        )
    elif c.spill > MAX_SPILL:
        why = (
            f"{c.spill:.1f} times the region's area outside it back-projects above one half "
            f"(at most {MAX_SPILL:g} for a target): its colours are common in the frame"
        )
    else:
        return c
    peak = ", ".join(f"{name} {value}" for name, value in c.peak)
    raise VisionError(
        f"the region {tuple(roi)} of the {frame.shape[1]}x{frame.shape[0]} frame holds no "
        f"distinct {target}: its colour model (strongest bin: {peak}) is not specific, {why}"
    )


def reference_model(
    frame: np.ndarray,
    roi: Window | None,
    find: Callable[[np.ndarray], Window],
    factory: Callable[..., ColorModel],
    model_options: dict[str, Any] | None,
    target: str,
) -> tuple[Window, ColorModel]:
    """The window and colour model a tracker's ``from_reference`` starts from.

    A caller's region must lie wholly inside the frame and pass
    :func:`check_reference_region`; a region found by ``find`` that fails the
    check only gives a :class:`~lapctl.errors.LapctlWarning` (the environments'
    trackers are built that way, and the check must not change what they track).

    Args:
        frame: Validated uint8 RGB reference frame.
        roi: The caller's window ``(x, y, w, h)``, or ``None`` to ``find`` it.
        find: Automatic detection, ``frame -> window``.
        factory: Colour model factory, ``(frame, window, **model_options) -> model``.
        model_options: Keyword arguments of ``factory``.
        target: What the region holds, for messages ("marker", "instrument tip").

    Raises:
        VisionError: On a region partly outside the frame, of zero size, or
            without a distinct target; when ``find`` finds nothing.
        TypeError: On an unknown model option (the caller turns it into a
            :class:`~lapctl.errors.ConfigurationError`).
    """
    window = find(frame) if roi is None else as_window(roi, frame.shape, clip=False)
    model = factory(frame, window, **(model_options or {}))
    try:
        check_reference_region(frame, model, window, target)
    except VisionError as exc:
        if roi is not None:
            raise VisionError(
                f"{exc}; draw the region around the {target}, or leave it out to find the "
                f"{target} automatically"
            ) from None
        warnings.warn(
            f"the automatically found {target} region may be wrong ({exc}); "
            f"pass the region around the {target} (roi)",
            LapctlWarning,
            stacklevel=3,
        )
    return window, model
