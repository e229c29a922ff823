import numpy as np
import pytest

from lapctl.errors import ConfigurationError, LapctlError, VisionError
from lapctl.vision import (
    CamShiftTracker,
    InstrumentTipTracker,
    MarkerTracker,
    backproject,
    find_instrument_tip,
    find_marker,
    marker_color_model,
)
from lapctl.vision.frames import as_rgb_frame, as_window
from lapctl.vision.synthetic import MARKER_RGB, draw_ellipse, tissue_background

BAD_FRAMES = [
    None,
    "frame.png",
    [[[0, 0, 0]] * 16] * 16,  # a list, not an array
    np.zeros((16, 16, 3), np.float32),
    np.zeros((16, 16, 3), np.uint16),
    np.zeros((16, 16), np.uint8),
    np.zeros((16, 16, 4), np.uint8),
    np.zeros((16, 16, 1), np.uint8),
    np.zeros((0, 0, 3), np.uint8),
    np.zeros((4, 16, 3), np.uint8),
    np.zeros((2, 16, 16, 3), np.uint8),
]


@pytest.fixture(scope="module")
def reference() -> np.ndarray:
    bg = tissue_background((64, 64), np.random.default_rng(0))
    return draw_ellipse(bg, (30.0, 30.0), 12.0, 8.0, 0.2, MARKER_RGB)


@pytest.mark.parametrize("bad", BAD_FRAMES, ids=range(len(BAD_FRAMES)))
def test_bad_frames_raise_vision_error(bad: object, reference: np.ndarray) -> None:
    tracker = MarkerTracker.from_reference(reference)
    calls = [
        lambda: as_rgb_frame(bad),
        lambda: tracker.update(bad),  # type: ignore[arg-type]
        lambda: MarkerTracker.from_reference(bad),  # type: ignore[arg-type]
        lambda: InstrumentTipTracker.from_reference(bad),  # type: ignore[arg-type]
        lambda: find_marker(bad),  # type: ignore[arg-type]
        lambda: find_instrument_tip(bad),  # type: ignore[arg-type]
        lambda: backproject(bad, tracker.model),  # type: ignore[arg-type]
    ]
    for call in calls:
        with pytest.raises(VisionError) as info:
            call()
        assert (
            "uint8" in str(info.value) or "shape" in str(info.value) or "pixels" in str(info.value)
        )


def test_error_message_says_what_is_expected() -> None:
    with pytest.raises(VisionError, match=r"dtype uint8.*float64"):
        as_rgb_frame(np.zeros((16, 16, 3)))
    with pytest.raises(VisionError, match=r"\(H, W, 3\).*\(16, 16, 4\)"):
        as_rgb_frame(np.zeros((16, 16, 4), np.uint8))


def test_frame_of_other_shape_is_refused(reference: np.ndarray) -> None:
    tracker = MarkerTracker.from_reference(reference)
    with pytest.raises(VisionError, match="tracker's shape"):
        tracker.update(np.zeros((32, 64, 3), np.uint8))


@pytest.mark.parametrize(
    "roi",
    [
        None,
        (1, 2, 3),
        (0, 0, 0, 5),
        (0, 0, 5, -1),
        (100, 100, 5, 5),
        (1.5, 2, 3, 4),
        "abcd",
        (True, 0, 4, 4),
    ],
)
def test_bad_roi(roi: object, reference: np.ndarray) -> None:
    with pytest.raises(VisionError):
        as_window(roi, reference.shape)
    if roi is not None:
        with pytest.raises(VisionError):
            MarkerTracker.from_reference(reference, roi)  # type: ignore[arg-type]


def test_roi_without_marker_colours_is_refused(reference: np.ndarray) -> None:
    dark = reference.copy()
    dark[:8, :8] = 5  # too dark for a hue: nothing passes the model's mask
    with pytest.raises(VisionError, match="no pixel"):
        marker_color_model(dark, (0, 0, 8, 8))


def test_no_marker_in_reference_is_a_clear_error() -> None:
    plain = tissue_background((64, 64), np.random.default_rng(0))
    with pytest.raises(VisionError, match="no marker found"):
        MarkerTracker.from_reference(plain)
    with pytest.raises(VisionError, match="no instrument tip"):
        InstrumentTipTracker.from_reference(plain)
    with pytest.raises(VisionError, match="no saturated"):
        find_marker(np.full((16, 16, 3), 128, np.uint8))


def test_bad_tracker_options(reference: np.ndarray) -> None:
    for kwargs in (
        {"search_margin": -1},
        {"min_confidence": 2.0},
        {"max_iterations": 0},
        {"max_iterations": 2**31 - 1},
        {"epsilon_px": float("nan")},
        {"epsilon_px": 0.5},
        {"min_mass_px": "x"},
    ):
        with pytest.raises(LapctlError):
            MarkerTracker.from_reference(reference, **kwargs)
    with pytest.raises(ConfigurationError, match="option"):
        MarkerTracker.from_reference(reference, no_such_option=1)
    with pytest.raises(ConfigurationError, match="no detector"):
        CamShiftTracker.from_reference(reference)


def test_reference_frame_is_not_modified(reference: np.ndarray) -> None:
    before = reference.copy()
    tracker = MarkerTracker.from_reference(reference)
    tracker.update(reference)
    np.testing.assert_array_equal(reference, before)


def test_non_contiguous_frames_work(reference: np.ndarray) -> None:
    big = np.zeros((64, 128, 3), np.uint8)
    big[:, ::2] = reference
    view = big[:, ::2]
    assert not view.flags["C_CONTIGUOUS"]
    tracker = MarkerTracker.from_reference(view)
    assert tracker.update(view).found


def test_a_one_pixel_threshold_stops_camshift_early_at_the_same_window(reference) -> None:
    """OpenCV compares whole-pixel shifts with round(eps**2): 1 px stops when the window
    stops; the former 0.5 px rounded to 0 and ran every iteration to the same estimates."""
    import cv2

    bg = tissue_background((64, 64), np.random.default_rng(1))
    frames = [
        draw_ellipse(bg, (30.0 + 1.5 * k, 30.0 - 1.0 * k), 12.0 - 0.3 * k, 8.0, 0.2 + 0.05 * k)
        for k in range(8)
    ]
    early = MarkerTracker.from_reference(reference)
    always = MarkerTracker.from_reference(reference)
    always._criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 10, 0.5)
    for frame in frames:
        a, b = early.update(frame), always.update(frame)
        assert a.found and b.found and a.window == b.window
        np.testing.assert_array_equal(a.features, b.features)
        assert (a.major, a.minor, a.angle, a.mass) == (b.major, b.minor, b.angle, b.mass)
    prob = np.zeros((64, 64), np.uint8)
    cv2.ellipse(prob, (40, 30), (10, 6), 30, 0, 360, 255, -1)
    n_early, win = cv2.meanShift(prob, (20, 15, 16, 16), early._criteria)
    n_always, win_always = cv2.meanShift(prob, (20, 15, 16, 16), always._criteria)
    assert win == win_always and n_early < n_always == 10


def test_bad_colour_models_moments_and_estimates_are_vision_errors(reference) -> None:
    from lapctl.vision import ColorModel
    from lapctl.vision.ellipse import ellipse_from_moments
    from lapctl.vision.estimate import InstrumentEstimate

    hist = np.ones((16,), np.float32)
    for kwargs in (
        {"histogram": "abc", "channels": (0,)},
        {"histogram": hist, "channels": None},
        {"histogram": np.ones((4, 4), np.float32), "channels": (0, 0)},
        {"histogram": hist, "channels": (0,), "mask_low": (0, 0, 999)},
        {"histogram": hist, "channels": (0,), "mask_low": (0, "a", 0)},
        {"histogram": hist, "channels": (True,)},
    ):
        with pytest.raises(VisionError):
            ColorModel(**kwargs)
    with pytest.raises(VisionError, match="ColorModel"):
        backproject(reference, None)
    with pytest.raises(VisionError, match="numbers"):
        ellipse_from_moments("one", 0, 0, 0, 0, 0)
    with pytest.raises(VisionError, match="numbers"):
        ellipse_from_moments(1, 0, 0, 0, 0, 0, offset=None)
    with pytest.raises(VisionError, match="non-negative map"):
        ellipse_from_moments(1, 0, 0, -5, 0, -5)
    assert ellipse_from_moments(1, 0, 0, -1e-12, 0, 0).major == 0.0  # rounding, not an error
    good = {"found": True, "center": (1.0, 2.0), "major": 3.0}
    assert InstrumentEstimate(**good).found
    for change in ({"found": "no"}, {"major": None}, {"center": "ab"}, {"minor": "x"}):
        with pytest.raises(VisionError):
            InstrumentEstimate(**{**good, **change})
