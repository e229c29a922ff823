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
