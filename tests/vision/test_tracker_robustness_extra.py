import numpy as np
import pytest

from lapctl.errors import ConfigurationError, VisionError
from lapctl.vision import InstrumentEstimate, MarkerTracker, fit_ellipse_moments


def _frame():
    import cv2

    f = np.full((64, 64, 3), (190, 40, 35), np.uint8)
    cv2.circle(f, (32, 32), 6, (13, 217, 64), -1)
    return f


def test_unknown_tracker_option_is_a_configuration_error():
    with pytest.raises(ConfigurationError, match="option"):
        MarkerTracker.from_reference(_frame(), no_such_option=1)


def test_complex_weights_rejected():
    with pytest.raises(VisionError, match="complex"):
        fit_ellipse_moments(np.ones((4, 4), dtype=complex))


@pytest.mark.parametrize(
    "kwargs",
    [
        {"center": [np.nan, 1.0]},
        {"center": [1.0, 2.0, 3.0]},
        {"features": np.zeros(7)},
        {"major": np.inf},
    ],
)
def test_estimate_enforces_its_documented_shapes(kwargs):
    base = {"found": True, "center": [1.0, 2.0], "major": 3.0, "features": np.zeros(3)}
    base.update(kwargs)
    with pytest.raises(VisionError):
        InstrumentEstimate(**base)
