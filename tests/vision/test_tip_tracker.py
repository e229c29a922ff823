import math

import numpy as np
import pytest

from lapctl.vision import InstrumentTipTracker, find_instrument_tip
from lapctl.vision.synthetic import degrade, draw_instrument, tissue_background


@pytest.mark.parametrize(("n", "textured"), [(128, False), (128, True), (512, True)])
def test_tip_tracker_follows_the_jaw_without_a_marker(n: int, textured: bool) -> None:
    s = n / 128
    rng = np.random.default_rng(2)
    bg = tissue_background((n, n), rng, textured=textured)
    tracker = None
    errors, majors = [], []
    for k in range(30):
        tip = (64 * s + 25 * s * math.cos(k / 10), 64 * s + 20 * s * math.sin(k / 7))
        jaw = 14 * s * (1 + 0.2 * math.sin(k / 8))
        frame, jaw_centre = draw_instrument(
            bg, tip, -2.3 + 0.3 * math.sin(k / 6), jaw_length_px=jaw, width_px=4 * s, marker=False
        )
        frame = degrade(frame, rng, noise_std=6.0, blur_sigma=0.7 * s)
        if tracker is None:
            tracker = InstrumentTipTracker.from_reference(frame)
            continue
        est = tracker.update(frame)
        assert est.found
        errors.append(math.hypot(*(est.center - np.array(jaw_centre))))
        majors.append(est.major / jaw)
    # centre of the tip region within a pixel (1.5 px at 512, where the jaw is 56 px long)
    assert np.median(errors) < 1.0 * max(1.0, s / 3)
    # the major axis of a rod's equal-moment ellipse is 1.155 x its length (plus round caps)
    assert 1.0 < np.median(majors) < 1.5


def test_tip_is_found_next_to_the_shaft_not_on_a_highlight() -> None:
    bg = tissue_background((128, 128), np.random.default_rng(0))
    frame, centre = draw_instrument(
        bg, (60.0, 70.0), -2.0, jaw_length_px=10, width_px=4, marker=False
    )
    frame[100:110, 10:22] = (240, 235, 232)  # a large specular highlight, not touching the shaft
    x, y, w, h = find_instrument_tip(frame)
    assert x <= centre[0] <= x + w and y <= centre[1] <= y + h


def test_tip_lost_when_instrument_leaves() -> None:
    bg = tissue_background((128, 128), np.random.default_rng(0))
    frame, _ = draw_instrument(bg, (60.0, 70.0), -2.0, jaw_length_px=10, width_px=4, marker=False)
    tracker = InstrumentTipTracker.from_reference(frame)
    assert tracker.update(frame).found
    assert not tracker.update(bg).found
    assert tracker.update(frame).found


def test_geometry_maps_the_jaw_to_the_marker_point() -> None:
    from lapctl.vision import InstrumentGeometry

    # synthetic instrument: jaw 14 x 4 px, marker 6.4 px wide centred 16.8 px behind the tip
    geometry = InstrumentGeometry(
        jaw_length_m=14.0, jaw_diameter_m=4.0, marker_offset_m=16.8, marker_diameter_m=6.4
    )
    rng = np.random.default_rng(4)
    bg = tissue_background((128, 128), rng)
    tracker = None
    errors, sizes = [], []
    for k in range(12):
        direction = -2.3 + 0.25 * k  # the shaft turns through more than a right angle
        tip = (60.0 + k, 66.0 - k)
        frame, _ = draw_instrument(bg, tip, direction, jaw_length_px=14, width_px=4, marker=False)
        frame = degrade(frame, rng, noise_std=4.0)
        marker = np.array(tip) + 16.8 * np.array([math.cos(direction), math.sin(direction)])
        if tracker is None:
            tracker = InstrumentTipTracker.from_reference(frame, geometry=geometry)
        est = tracker.update(frame)
        assert est.found
        errors.append(math.hypot(*(est.center - marker)))
        sizes.append(est.major / 6.4)
    assert np.median(errors) < 1.5
    assert 0.8 < np.median(sizes) < 1.3


def test_bad_geometry() -> None:
    from lapctl.errors import ConfigurationError
    from lapctl.vision import InstrumentGeometry

    with pytest.raises(ConfigurationError):
        InstrumentGeometry(jaw_length_m=0.0)
    bg = tissue_background((64, 64), np.random.default_rng(0))
    frame, _ = draw_instrument(bg, (30.0, 30.0), -2.0, jaw_length_px=10, width_px=4, marker=False)
    with pytest.raises(ConfigurationError):
        InstrumentTipTracker.from_reference(frame, geometry="urdf")  # type: ignore[arg-type]


def test_instrument_model_tolerates_a_brighter_jaw_but_not_white() -> None:
    """The jaw brightens as the camera turns (scenario C); white stays background."""
    import cv2

    from lapctl.errors import VisionError
    from lapctl.vision import instrument_color_model

    frame = np.full((64, 64, 3), (190, 40, 35), np.uint8)
    frame[20:30, 20:40] = (140, 145, 152)  # steel, V = 152 (saturation 16)
    later = frame.copy()
    later[20:30, 20:40] = (171, 177, 185)  # the same steel, 33 levels brighter
    later[0:10, 40:64] = (255, 255, 255)  # the void beyond the tissue's edge
    hsv = cv2.cvtColor(later, cv2.COLOR_RGB2HSV)
    spread = instrument_color_model(frame, (18, 18, 24, 14))
    narrow = instrument_color_model(frame, (18, 18, 24, 14), value_spread=0)
    jaw_spread = float(spread.backproject_hsv(hsv)[20:30, 20:40].mean())
    jaw_narrow = float(narrow.backproject_hsv(hsv)[20:30, 20:40].mean())
    assert jaw_spread > 150 > jaw_narrow
    assert float(spread.backproject_hsv(hsv)[0:10, 40:64].max()) == 0.0
    with pytest.raises(VisionError, match="value_spread"):
        instrument_color_model(frame, (18, 18, 24, 14), value_spread=-1)
