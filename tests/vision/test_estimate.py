"""The one estimate type: a ground-truth reading, and a vision package free of heavy imports."""

from __future__ import annotations

import numpy as np
import pytest

from lapctl.camera import CameraIntrinsics
from lapctl.errors import VisionError
from lapctl.vision import InstrumentEstimate


def test_from_features_is_the_estimate_of_those_features() -> None:
    est = InstrumentEstimate.from_features([0.25, -0.5, 0.2], 128, 96)
    assert est.found and est.features.tolist() == [0.25, -0.5, 0.2]
    cam = CameraIntrinsics(128, 96)
    np.testing.assert_allclose(cam.pixels_to_features(est.center), [0.25, -0.5])
    assert est.major == pytest.approx(0.2 * 128)
    assert not est.features.flags.writeable


@pytest.mark.parametrize("features", [[np.nan, 0, 0.1], [0, np.inf, 0.1], [0, 0, 0.0], [0, 0, -1]])
def test_features_no_camera_can_see_are_not_found(features) -> None:
    est = InstrumentEstimate.from_features(features, 64)
    assert not est.found and est.features.tolist() == [0.0, 0.0, 0.0]


@pytest.mark.parametrize(
    ("features", "width"), [([0.1, 0.2], 64), ("abc", 64), ([0.1, 0.0, 0.2], 4), ([0, 0, 1], 2.5)]
)
def test_bad_input_raises(features, width) -> None:
    with pytest.raises(VisionError):
        InstrumentEstimate.from_features(features, width)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"center": [np.nan, 1.0]},
        {"center": [1.0, 2.0, 3.0]},
        {"features": np.zeros(7)},
        {"major": np.inf},
    ],
)
def test_estimate_enforces_its_documented_shapes(kwargs) -> None:
    base = {"found": True, "center": [1.0, 2.0], "major": 3.0, "features": np.zeros(3)}
    with pytest.raises(VisionError):
        InstrumentEstimate(**{**base, **kwargs})


@pytest.mark.parametrize(
    "kwargs, message",
    [  # each was kept as given: a confidence of 5, a negative axis, a 2-number window
        ({"confidence": 5.0}, "confidence in"),
        ({"confidence": -0.1}, "confidence in"),
        ({"major": -1.0}, "major, minor and mass >= 0"),
        ({"minor": -1.0}, "major, minor and mass >= 0"),
        ({"mass": -3.0}, "major, minor and mass >= 0"),
        ({"window": (1, 2)}, "window must be"),
        ({"window": (1, 2, 0, 4)}, "window must have width and height >= 1"),
        ({"window": (1.0, 2, 3, 4)}, "window must be"),
        ({"window": "abcd"}, "window must be"),
    ],
)
def test_estimate_enforces_its_documented_ranges(kwargs, message) -> None:
    base = {"found": True, "center": [1.0, 2.0], "major": 3.0, "features": np.zeros(3)}
    with pytest.raises(VisionError, match=message):
        InstrumentEstimate(**{**base, **kwargs})
    est = InstrumentEstimate(**{**base, "window": np.array([1, 2, 3, 4]), "confidence": 1.0})
    assert est.window == (1, 2, 3, 4) and all(type(v) is int for v in est.window)


def test_a_tracker_refuses_a_frame_shape_of_floats_and_a_colour_model_without_bins() -> None:
    from lapctl.vision import CamShiftTracker, ColorModel, marker_color_model

    frame = np.zeros((32, 32, 3), np.uint8)
    frame[8:20, 8:20] = (0, 255, 0)
    model = marker_color_model(frame, (8, 8, 12, 12))
    for shape in ((127.9, 128.2), ("128", "128")):  # int() made them 127 x 128, 128 x 128
        with pytest.raises(VisionError, match="frame_shape must be integers"):
            CamShiftTracker(model, shape)
    assert CamShiftTracker(model, np.array([32, 32, 3])).frame_shape == (32, 32)
    with pytest.raises(VisionError, match="at least one bin"):  # was OpenCV's assertion later
        ColorModel(np.ones((0,)), (0,))
