"""Regression: a large, shaded marker partly hidden by the shaft, at 512 px.

The simulator's marker at 512 px is up to ~110 px across and, seen obliquely,
the shaft hides a strip of it, so the visible region is a crescent. CAMShift's
window settles on part of such a region; the tracker must still report the
moments of the whole visible region (the simulator's ground truth: the binary
mask's moments), and keep it when the marker moves by tens of pixels a frame.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from lapctl.vision import MarkerTracker

_N = 512
_TISSUE = (190, 40, 35)
_SHAFT = (20, 20, 23)


def _frame(center: tuple[float, float], seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Frame with a shaded green ellipse (110 × 80 px) cut by a black shaft, and its mask."""
    rng = np.random.default_rng(seed)
    u, v = (int(round(c)) for c in center)
    disc = np.zeros((_N, _N), np.uint8)
    cv2.ellipse(disc, (u, v), (55, 40), 35, 0, 360, 1, -1)
    shaft = np.zeros((_N, _N), np.uint8)
    # the shaft leaves the disc off-centre: the visible part is lopsided
    cv2.line(shaft, (u + 6, v - 4), (u + 300, v - 200), 1, 52)
    cv2.circle(shaft, (u + 6, v - 4), 26, 1, -1)
    mask = (disc > 0) & (shaft == 0)
    # hue and saturation fixed, value shaded across the disc (the scope's light)
    xs = np.arange(_N, dtype=np.float64)[None, :]
    ys = np.arange(_N, dtype=np.float64)[:, None]
    value = np.clip(195.0 - 0.9 * (xs - u) - 0.5 * (ys - v), 110, 200)
    hsv = np.zeros((_N, _N, 3), np.uint8)
    hsv[..., 0], hsv[..., 1] = 67, 241
    hsv[..., 2] = value.astype(np.uint8)
    green = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
    frame = np.empty((_N, _N, 3), np.uint8)
    frame[:] = _TISSUE
    frame[mask] = green[mask]
    frame[shaft > 0] = _SHAFT
    noise = rng.normal(0.0, 2.0, frame.shape)
    frame = np.clip(frame + noise, 0, 255).astype(np.uint8)
    return frame, mask


def _truth(mask: np.ndarray) -> tuple[np.ndarray, float]:
    m = cv2.moments(mask.astype(np.uint8), binaryImage=True)
    cov = np.array([[m["mu20"], m["mu11"]], [m["mu11"], m["mu02"]]]) / m["m00"]
    centre = np.array([m["m10"], m["m01"]]) / m["m00"]
    return centre, 4.0 * math.sqrt(float(np.linalg.eigvalsh(cov)[1]))


def test_window_on_part_of_a_large_occluded_marker() -> None:
    frame, mask = _frame((250.0, 262.0), seed=0)
    centre, major = _truth(mask)
    assert major > 100  # a large marker, as at 512 px
    tracker = MarkerTracker.from_reference(frame)
    # start where CAMShift settles on such a target: a window over part of it
    tracker.reset((int(centre[0]) - 40, int(centre[1]) - 30, 35, 60))
    est = tracker.update(frame)
    assert est.found
    assert np.hypot(*(est.center - centre)) < 0.5
    assert est.major == pytest.approx(major, rel=0.03)


def test_large_marker_moving_fast() -> None:
    first, _ = _frame((150.0, 160.0), seed=1)
    tracker = MarkerTracker.from_reference(first)
    tracker.update(first)
    errors, size_errors = [], []
    for k in range(1, 6):  # 45 px a frame, as an IBVS step moves it at 512 px
        frame, mask = _frame((150.0 + 36.0 * k, 160.0 + 27.0 * k), seed=1 + k)
        centre, major = _truth(mask)
        est = tracker.update(frame)
        assert est.found
        errors.append(float(np.hypot(*(est.center - centre))))
        size_errors.append(abs(est.major / major - 1.0))
    assert max(errors) < 0.5
    assert max(size_errors) < 0.03


#: The visible marker of ``LapRecover-v0`` (scenario A, 512 px) after IBVS settled, as a
#: polygon around the image centre (the segmentation mask's outline): a crescent, the
#: shaft hiding the middle of the disc. CAMShift's window settled on its left horn
#: ``(236, 219, 35, 70)``, and one refit in the window's box cut the right horn off
#: (1.25 px of centre bias in x).
_CRESCENT = [
    (-9, -33), (-20, -23), (-22, -18), (-22, -5), (-20, 1), (-12, 14), (-4, 21), (7, 26),
    (17, 26), (27, 20), (32, 15), (34, 10), (34, 0), (32, -1), (18, 9), (7, 7), (-2, -2),
    (-5, -10), (-5, -15), (-3, -20), (7, -28), (10, -32), (5, -34),
]  # fmt: skip


def test_crescent_from_the_simulator() -> None:
    mask = np.zeros((_N, _N), np.uint8)
    cv2.fillPoly(mask, [np.array(_CRESCENT, np.int32) + _N // 2], 1)
    frame = np.empty((_N, _N, 3), np.uint8)
    frame[:] = _TISSUE
    frame[mask > 0] = (13, 217, 64)
    centre, major = _truth(mask > 0)
    tracker = MarkerTracker.from_reference(frame)
    tracker.reset((236, 219, 35, 70))
    for _ in range(3):  # and it stays there, frame after frame
        est = tracker.update(frame)
        assert np.hypot(*(est.center - centre)) < 0.1
        assert est.major == pytest.approx(major, rel=0.01)
