"""Checks of the reference region a colour model is learnt from.

A colour model learnt from a region that holds no distinct target (tissue only,
say) back-projects onto the whole frame, and a tracker built on it "finds" an
ellipse the size of the frame in every frame. :func:`region_contrast` measures
how well a model separates its region from the rest of the frame, and
:func:`check_reference_region` refuses a region whose model does not.

Three measurements of the model back-projected into the whole frame decide:

* **share**: the fraction of the back-projected probability mass that lies
  inside the region. A distinct target's colours occur (almost) only there, so
  the share is near 1 however loosely the region is drawn around the target; a
  background colour occurs all over the frame, so its share is about the
  region's area over the frame's.
* **inside**: the mean probability (0..1) inside the region; a region where
  only a few pixels pass the model's mask has a share of 1 but holds no target.
* **coverage**: the fraction of the frame above one half (the tracker's global
  search threshold); a model that covers most of the frame tracks the frame.

A region is accepted when ``share >= MIN_SHARE``, ``inside >= MIN_INSIDE`` and
``coverage <= MAX_COVERAGE``. The thresholds come from measurements on the
environments' own frames (128 px, scenarios A, B, C, tasks ``recover`` and
``track``, 4 episodes of 10 frames each; see ``docs/concepts/vision.rst``):
the automatically detected marker (A, B) and tip (C) regions, 206 of them, had
a share of at least 0.918, an inside of at least 0.36 and a coverage of at most
0.021; of 9658 background regions (20 x 20 and 5 x 5 windows clear of the
target, with the marker's and the tip's model), those with an inside of at
least 0.1 had a share of at most 0.505, and those with a share of at least 0.75
an inside of at most 0.012. No background region passed all three tests, and
no target region failed one.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any, NamedTuple

import cv2
import numpy as np

from lapctl.errors import LapctlWarning, VisionError
from lapctl.vision.backprojection import backproject_region
from lapctl.vision.color_model import ColorModel
from lapctl.vision.frames import Window, as_rgb_frame, as_window

__all__ = [
    "MIN_SHARE",
    "MIN_INSIDE",
    "MAX_COVERAGE",
    "RegionContrast",
    "region_contrast",
    "check_reference_region",
    "reference_model",
]

#: Smallest share of the back-projected mass inside the region (targets >= 0.918,
#: background regions with some probability <= 0.505).
MIN_SHARE = 0.75
#: Smallest mean probability inside the region (targets >= 0.36; background
#: regions with a share of at least 0.75 <= 0.012).
MIN_INSIDE = 0.1
#: Largest fraction of the frame above one half (targets <= 0.021).
MAX_COVERAGE = 0.5

#: Probability (0..255) above which a pixel counts as the target; the tracker's
#: global search uses the same threshold.
_THRESHOLD = 127


class RegionContrast(NamedTuple):
    """How well a colour model separates its reference region from the rest of the frame.

    Attributes:
        inside: Mean back-projected probability (0..1) inside the region.
        outside: Mean back-projected probability (0..1) outside the region.
        coverage: Fraction of the frame's pixels above one half.
        share: Fraction of the back-projected mass (the sum of the probabilities)
            that lies inside the region; 0 when nothing back-projects.
        peak: The model's strongest bin, as ``(channel, value)`` pairs at the bin's
            centre (hue in OpenCV's 0..179, saturation and value in 0..255).
    """

    inside: float
    outside: float
    coverage: float
    share: float
    peak: tuple[tuple[str, int], ...]


_NAMES = {0: "hue", 1: "saturation", 2: "value"}
_SPANS = {0: 180.0, 1: 256.0, 2: 256.0}


def region_contrast(frame: np.ndarray, model: ColorModel, roi: Window) -> RegionContrast:
    """Measure the contrast of ``model`` between ``roi`` and the rest of ``frame``.

    Args:
        frame: uint8 RGB frame the model was learnt from.
        model: The colour model.
        roi: Window ``(x, y, w, h)`` inside the frame.

    Returns:
        The measurements.

    Raises:
        VisionError: On a bad frame or model, or a window not inside the frame.

    Example:
        >>> import numpy as np
        >>> from lapctl.vision import marker_color_model
        >>> frame = np.full((32, 32, 3), (200, 30, 30), np.uint8)
        >>> frame[10:20, 10:20] = (13, 217, 64)
        >>> c = region_contrast(frame, marker_color_model(frame, (8, 8, 14, 14)), (8, 8, 14, 14))
        >>> round(c.inside, 2), c.outside, c.share
        (0.51, 0.0, 1.0)
    """
    frame = as_rgb_frame(frame)
    x, y, w, h = roi
    height, width = frame.shape[:2]
    if w < 1 or h < 1 or x < 0 or y < 0 or x + w > width or y + h > height:
        raise VisionError(f"roi {tuple(roi)} is not inside the {width}x{height} frame")
    prob = backproject_region(frame, model, (0, 0, width, height))
    try:
        _, above = cv2.threshold(prob, _THRESHOLD, 1, cv2.THRESH_BINARY)
    except cv2.error as exc:  # pragma: no cover - validated input
        raise VisionError(f"thresholding failed: {exc.msg.strip()}") from exc
    area = w * h
    total_mass = float(prob.sum())
    in_mass = float(prob[y : y + h, x : x + w].sum())
    rest = height * width - area
    outside = (total_mass - in_mass) / (255.0 * rest) if rest > 0 else 0.0
    hist = model.histogram
    index = np.unravel_index(int(np.argmax(hist)), hist.shape)
    peak = tuple(
        (_NAMES[c], int((i + 0.5) * _SPANS[c] / hist.shape[axis]))
        for axis, (c, i) in enumerate(zip(model.channels, index, strict=True))
    )
    return RegionContrast(
        inside=in_mass / (255.0 * area),
        outside=outside,
        coverage=int(above.sum()) / (height * width),
        share=in_mass / total_mass if total_mass > 0.0 else 0.0,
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
        VisionError: When the model fails one of the three tests (the module's
            docstring): the region holds the background's colours, too few
            pixels of the model's colours, or the model covers most of the frame.
    """
    c = region_contrast(frame, model, roi)
    if c.share >= MIN_SHARE and c.inside >= MIN_INSIDE and c.coverage <= MAX_COVERAGE:
        return c
    peak = ", ".join(f"{name} {value}" for name, value in c.peak)
    if c.coverage > MAX_COVERAGE:
        why = f"it back-projects onto {100.0 * c.coverage:.1f} % of the frame"
    elif c.inside < MIN_INSIDE:
        why = f"its mean probability inside the region is {c.inside:.3f} (< {MIN_INSIDE:g})"
    else:
        why = (
            f"only {100.0 * c.share:.1f} % of its back-projection lies inside the region "
            f"(< {100.0 * MIN_SHARE:g} %): the region's colours are the background's"
        )
    raise VisionError(
        f"the region {tuple(roi)} of the {frame.shape[1]}x{frame.shape[0]} frame holds no "
        f"distinct {target}: its colour model (strongest bin: {peak}) is not specific, {why}; "
        f"draw the region around the {target}, or leave it out to find the {target} "
        "automatically"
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

    A region given by the caller must lie wholly inside the frame (it is not
    clipped) and hold a distinct target (:func:`check_reference_region`), or it
    is refused. A region found by ``find`` (``roi=None``) was chosen as a
    distinct blob already; should its model still fail the check, a
    :class:`~lapctl.errors.LapctlWarning` says so and the model is used (the
    environments' trackers build their models this way, and the check must not
    change what they track).

    Args:
        frame: Validated uint8 RGB reference frame.
        roi: The caller's window ``(x, y, w, h)``, or ``None`` to ``find`` it.
        find: Automatic detection, ``frame -> window``.
        factory: Colour model factory, ``(frame, window, **model_options) -> model``.
        model_options: Keyword arguments of ``factory``.
        target: What the region holds, for messages ("marker", "instrument tip").

    Returns:
        The window and the model.

    Raises:
        VisionError: On a region partly outside the frame, of zero size, or
            without a distinct target; when ``find`` finds nothing.
        TypeError: On an unknown model option (the caller turns it into a
            :class:`~lapctl.errors.ConfigurationError`).
    """
    if roi is None:
        window = find(frame)
        model = factory(frame, window, **(model_options or {}))
        try:
            check_reference_region(frame, model, window, target)
        except VisionError as exc:
            warnings.warn(
                f"the automatically found {target} region may be wrong: {exc}",
                LapctlWarning,
                stacklevel=3,
            )
        return window, model
    window = as_window(roi, frame.shape, clip=False)
    model = factory(frame, window, **(model_options or {}))
    check_reference_region(frame, model, window, target)
    return window, model
