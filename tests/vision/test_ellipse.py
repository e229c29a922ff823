import math

import numpy as np
import pytest

from lapctl.errors import VisionError
from lapctl.vision import Ellipse, ellipse_from_moments, fit_ellipse_moments
from lapctl.vision.synthetic import ellipse_coverage


def _angle_diff(a: float, b: float) -> float:
    d = (a - b) % math.pi
    return min(d, math.pi - d)


@pytest.mark.parametrize("seed", range(20))
def test_analytic_ellipses(seed: int) -> None:
    rng = np.random.default_rng(seed)
    major = rng.uniform(8.0, 60.0)
    minor = major * rng.uniform(0.3, 1.0)
    angle = rng.uniform(-math.pi / 2, math.pi / 2)
    center = (rng.uniform(35.0, 93.0), rng.uniform(35.0, 93.0))
    w = ellipse_coverage((128, 128), center, major, minor, angle, supersample=16)
    e = fit_ellipse_moments(w)
    assert e is not None
    assert math.hypot(e.center[0] - center[0], e.center[1] - center[1]) < 0.3
    assert abs(e.major / major - 1.0) < 0.015
    assert abs(e.minor / minor - 1.0) < 0.06
    if minor < 0.85 * major:
        assert _angle_diff(e.angle, angle) < math.radians(2.0)


def test_small_disc_bias_is_bounded() -> None:
    # documented: point-weight moments overestimate small anti-aliased discs slightly
    for d in (6.0, 10.0):
        w = ellipse_coverage((32, 32), (15.3, 16.1), d, d, 0.0, supersample=32)
        e = fit_ellipse_moments(w)
        assert e is not None
        assert 0.0 < e.major / d - 1.0 < (0.045 if d < 8 else 0.015)


def test_empty_map_gives_none() -> None:
    assert fit_ellipse_moments(np.zeros((10, 12))) is None
    assert fit_ellipse_moments(np.zeros((10, 12), np.uint8)) is None


def test_single_pixel() -> None:
    w = np.zeros((9, 9))
    w[4, 6] = 3.0
    e = fit_ellipse_moments(w)
    assert e == Ellipse((6.0, 4.0), 0.0, 0.0, 0.0)


def test_angle_convention_down_right_is_positive() -> None:
    # major axis along the image diagonal from top-left to bottom-right (+u, +v)
    w = np.eye(40)
    e = fit_ellipse_moments(w)
    assert e is not None
    assert e.angle == pytest.approx(math.pi / 4, abs=1e-9)
    e2 = fit_ellipse_moments(np.fliplr(np.eye(40)))
    assert e2 is not None and e2.angle == pytest.approx(-math.pi / 4, abs=1e-9)


def test_vertical_angle_is_half_pi() -> None:
    w = np.zeros((40, 40))
    w[5:35, 20] = 1.0
    e = fit_ellipse_moments(w)
    assert e is not None and e.angle == pytest.approx(math.pi / 2)


def test_uint8_and_float_agree_and_input_untouched() -> None:
    w = (ellipse_coverage((64, 64), (30.0, 33.0), 20.0, 10.0, 0.7) * 255).astype(np.uint8)
    before = w.copy()
    a = fit_ellipse_moments(w)
    b = fit_ellipse_moments(w.astype(np.float32) / 255.0)
    assert a is not None and b is not None
    np.testing.assert_allclose([*a.center, *a[1:]], [*b.center, *b[1:]], rtol=1e-6, atol=1e-9)
    np.testing.assert_array_equal(w, before)


def test_moments_helper_matches_opencv_offset() -> None:
    import cv2

    w = ellipse_coverage((64, 64), (30.0, 33.0), 20.0, 10.0, 0.7).astype(np.float32)
    sub = w[10:60, 5:55]
    m = cv2.moments(sub, False)
    e = ellipse_from_moments(m["m00"], m["m10"], m["m01"], m["mu20"], m["mu11"], m["mu02"], (5, 10))
    full = fit_ellipse_moments(w)
    assert e is not None and full is not None
    np.testing.assert_allclose([*e.center, *e[1:]], [*full.center, *full[1:]], atol=1e-4)
    assert ellipse_from_moments(0.0, 0, 0, 0, 0, 0) is None


@pytest.mark.parametrize(
    "bad",
    [
        None,
        "abc",
        [[1, 2], [3]],
        np.zeros((3,)),
        np.zeros((3, 3, 3)),
        np.zeros((0, 4)),
        np.array([[1.0, np.nan]]),
        np.array([[1.0, np.inf]]),
        np.array([[1.0, -1.0]]),
        np.array([["a", "b"]]),
    ],
)
def test_bad_weights_raise_vision_error(bad: object) -> None:
    with pytest.raises(VisionError):
        fit_ellipse_moments(bad)  # type: ignore[arg-type]


def test_complex_weights_are_refused() -> None:
    with pytest.raises(VisionError, match="complex"):
        fit_ellipse_moments(np.ones((4, 4), dtype=complex))
