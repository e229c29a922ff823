"""Two markers, two colour models: the pair tracker on synthetic frames with ground truth."""

from __future__ import annotations

import numpy as np
import pytest

from lapctl.camera import CameraIntrinsics
from lapctl.errors import ConfigurationError, VisionError
from lapctl.vision import InstrumentEstimate, PairEstimate, PairMarkerTracker, find_marker_of_color
from lapctl.vision.synthetic import (
    MARKER_RGB,
    PAIR_MARKER_RGB,
    draw_ellipse,
    tissue_background,
)

CAM = CameraIntrinsics(128, 128)


def _frame(left_uv, right_uv, *, textured=False, seed=0, major=14.0):
    rng = np.random.default_rng(seed)
    frame = tissue_background((128, 128), rng, textured=textured)
    if left_uv is not None:
        frame = draw_ellipse(frame, left_uv, major, 0.7 * major, 0.4, MARKER_RGB)
    if right_uv is not None:
        frame = draw_ellipse(frame, right_uv, major, 0.6 * major, -0.8, PAIR_MARKER_RGB)
    return frame


@pytest.mark.parametrize("textured", [False, True])
@pytest.mark.parametrize("seed", range(3))
def test_pair_tracker_finds_each_marker_by_its_colour(textured, seed):
    rng = np.random.default_rng(100 + seed)
    left = tuple(rng.uniform([20, 20], [60, 108]))
    right = tuple(rng.uniform([70, 20], [108, 108]))
    pair = PairMarkerTracker().update(_frame(left, right, textured=textured, seed=seed))
    assert pair.found and pair.lost == ()
    np.testing.assert_allclose(pair.left.center, left, atol=0.6)
    np.testing.assert_allclose(pair.right.center, right, atol=0.6)
    fl, fr = CAM.pixels_to_features(np.array(left)), CAM.pixels_to_features(np.array(right))
    truth = [*(0.5 * (fl + fr)), 0.5 * np.linalg.norm(fl - fr)]
    np.testing.assert_allclose(pair.features, truth, atol=0.01)


def test_each_tracker_keeps_its_own_colour_when_the_markers_swap_sides():
    tracker = PairMarkerTracker()
    path = np.linspace(0.0, 1.0, 12)
    for t in path:  # the markers cross each other's places, never overlapping
        left = (30 + 70 * t, 50.0)
        right = (100 - 70 * t, 80.0)
        pair = tracker.update(_frame(left, right))
        assert pair.found
        np.testing.assert_allclose(pair.left.center, left, atol=0.6)
        np.testing.assert_allclose(pair.right.center, right, atol=0.6)


def test_a_marker_out_of_view_is_lost_alone_and_found_again():
    tracker = PairMarkerTracker()
    assert tracker.update(_frame((40, 64), (90, 64))).found
    pair = tracker.update(_frame((40, 64), None))
    assert not pair.found and pair.lost == ("right",) and pair.features is None
    assert pair.left.found and not pair.right.found
    np.testing.assert_allclose(pair.left.center, (40, 64), atol=0.6)
    pair = tracker.update(_frame(None, None))
    assert pair.lost == ("left", "right")
    pair = tracker.update(_frame((44, 60), (86, 70)))
    assert pair.found
    np.testing.assert_allclose(pair.right.center, (86, 70), atol=0.6)


def test_a_marker_missing_from_the_first_frame_is_found_later():
    tracker = PairMarkerTracker()
    pair = tracker.update(_frame(None, (90, 64)))
    assert pair.lost == ("left",)
    assert tracker.update(_frame((30, 64), (90, 64))).found
    tracker.reset()
    assert tracker.update(_frame((30, 64), None)).lost == ("right",)


def test_find_marker_of_color_and_its_errors():
    frame = _frame((40, 64), (90, 64))
    x, y, w, h = find_marker_of_color(frame, PAIR_MARKER_RGB)
    assert x <= 90 <= x + w and y <= 64 <= y + h
    with pytest.raises(VisionError, match="no marker of colour"):
        find_marker_of_color(_frame((40, 64), None), PAIR_MARKER_RGB)
    with pytest.raises(VisionError):
        find_marker_of_color(frame, (1, 2))  # type: ignore[arg-type]


def test_pair_estimate_features_and_decide_reads_it():
    left = InstrumentEstimate.from_features([-0.5, 0.2, 0.15], 128)
    right = InstrumentEstimate.from_features([0.5, 0.0, 0.12], 128)
    pair = PairEstimate(left, right)
    np.testing.assert_allclose(pair.features, [0.0, 0.1, 0.5 * np.hypot(1.0, 0.2)])
    assert isinstance(pair, tuple) and len(pair) == 2  # what decide takes for a pair


@pytest.mark.parametrize(
    "kwargs",
    [
        {"colors": (MARKER_RGB, MARKER_RGB)},
        {"colors": (MARKER_RGB,)},
        {"colors": ((0, 0, 300), MARKER_RGB)},
        {"no_such_option": 1},
        # option values, checked before any marker is found (they were at the first find)
        {"min_confidence": 2.0},
        {"epsilon_px": 0.5},
        {"max_iterations": 0},
    ],
)
def test_bad_pair_tracker_arguments_are_refused(kwargs):
    with pytest.raises(ConfigurationError):
        PairMarkerTracker(**kwargs)


def test_marker_colours_are_three_integers_not_cast() -> None:
    # int() and numpy's uint8 cast took 13.9 as 13, "13" as 13 and True as 1
    from lapctl.errors import ConfigurationError, VisionError
    from lapctl.vision import PairMarkerTracker, find_marker_of_color
    from lapctl.vision.synthetic import MARKER_RGB, PAIR_MARKER_RGB

    frame = np.full((64, 64, 3), (185, 45, 40), np.uint8)
    for bad in ((13.9, 217, 64), ("13", "217", "64"), (True, 217, 64), (300, 0, 0), "red"):
        with pytest.raises(ConfigurationError, match="each of colors must be three integers"):
            PairMarkerTracker(colors=(bad, PAIR_MARKER_RGB))
        with pytest.raises(VisionError, match="rgb must be three integers 0..255"):
            find_marker_of_color(frame, bad)  # type: ignore[arg-type]
    colours = PairMarkerTracker(colors=(np.array(MARKER_RGB), PAIR_MARKER_RGB)).colors
    assert colours == (MARKER_RGB, PAIR_MARKER_RGB) and type(colours[0][0]) is int
