"""The camera model (lapctl.camera): pinhole projection, the lens, undistortion back to the pinhole."""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest

from lapctl.camera import CameraIntrinsics, LensDistortion, polygon_ellipse
from lapctl.errors import ConfigurationError

CAM = CameraIntrinsics(128, 128)
LENS = LensDistortion(-0.2, 0.02)
SCOPE = CameraIntrinsics(128, 128, lens=LENS)


# --- the lens (moved here from lapctl.sim.optics with LensDistortion) -------------------


@pytest.mark.parametrize("size", [128, 512])
@pytest.mark.parametrize("k1, k2", [(-0.3, 0.05), (-0.12, 0.01), (0.1, -0.02)])
def test_distortion_round_trip_is_sub_pixel(size, k1, k2):
    cam = CameraIntrinsics(size, size)
    lens = LensDistortion(k1, k2)
    uv = np.random.default_rng(3).uniform(0, size - 1, (500, 2))
    seen = lens.distort_points(uv, cam)
    assert np.abs(lens.undistort_points(seen, cam) - uv).max() < 1e-3
    assert np.abs(lens.distort_points(lens.undistort_points(uv, cam), cam) - uv).max() < 1e-3


def test_distortion_is_the_radial_polynomial():
    lens = LensDistortion(-0.2, 0.03)
    uv = np.array([[10.0, 20.0], [100.0, 64.0], [63.5, 63.5]])
    x, y = (uv[:, 0] - CAM.cx) / CAM.fx, (uv[:, 1] - CAM.cy) / CAM.fy
    r2 = x * x + y * y
    s = 1 - 0.2 * r2 + 0.03 * r2 * r2
    expected = np.c_[CAM.fx * x * s + CAM.cx, CAM.fy * y * s + CAM.cy]
    assert np.allclose(lens.distort_points(uv, CAM), expected, atol=1e-9)
    assert np.array_equal(LensDistortion().distort_points(uv, CAM), uv)


def test_the_image_warp_moves_a_point_where_distort_points_does():
    lens = LensDistortion(-0.25, 0.05)
    for point in ([20.0, 30.0], [110.0, 100.0], [64.0, 12.0]):
        img = np.zeros((128, 128), dtype=np.float32)
        cv2.circle(img, (round(point[0] * 16), round(point[1] * 16)), 32, 1.0, -1, cv2.LINE_AA, 4)
        m = cv2.moments(lens.warp(img, CAM))
        centroid = np.array([m["m10"] / m["m00"], m["m01"] / m["m00"]])
        target = lens.distort_points([point], CAM)[0]
        assert np.linalg.norm(centroid - target) < 0.15, (point, centroid, target)


def test_the_nearest_warp_keeps_labels_and_a_bad_interpolation_is_refused():
    labels = np.zeros((128, 128), np.uint8)
    labels[40:90, 30:100] = 7
    out = LENS.warp(labels, CAM, interpolation="nearest")
    assert set(np.unique(out)) <= {0, 7} and (out == 7).sum() > 0
    with pytest.raises(ConfigurationError, match="interpolation"):
        LENS.warp(labels, CAM, interpolation=cv2.INTER_NEAREST)  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError, match="shape"):
        LENS.warp(labels[:64], CAM)


def test_distortion_that_folds_over_inside_the_image_is_refused():
    with pytest.raises(ConfigurationError, match="folds over"):
        LensDistortion(k1=-0.5).check(CAM)
    with pytest.raises(ConfigurationError, match="folds over"):
        CameraIntrinsics(128, 128, lens=LensDistortion(k1=-0.2))  # no k2: folds in the corners
    LensDistortion(k1=-0.3, k2=0.05).check(CAM)


def test_the_fold_radius_is_where_the_distorted_radius_stops_growing():
    for lens in (LensDistortion(-0.2), LensDistortion(-0.2, 0.01), LensDistortion(0.1, -0.05)):
        r = lens.fold_radius
        slope = 1 + 3 * lens.k1 * r**2 + 5 * lens.k2 * r**4
        assert abs(slope) < 1e-9
        grid = np.linspace(0, r, 1000)
        assert np.all(1 + 3 * lens.k1 * grid**2 + 5 * lens.k2 * grid**4 > -1e-9)
    assert LensDistortion(-0.2, 0.02).fold_radius == math.inf
    assert LensDistortion(0.1).fold_radius == math.inf


def test_points_beyond_the_fold_stay_outside_the_image():
    lens = LensDistortion(-0.12, 0.0)  # folds at r = 1.67, beyond the image's corner (0.98)
    r = np.linspace(0.0, 5.0, 400)
    uv = np.c_[CAM.cx + r * CAM.fx, np.full_like(r, CAM.cy)]
    seen_r = (lens.distort_points(uv, CAM)[:, 0] - CAM.cx) / CAM.fx
    assert np.all(np.diff(seen_r) > 0)  # still one-to-one along the ray
    assert np.all(seen_r[r > lens.fold_radius] > 1.0)  # outside the image (half width 0.69)


def test_bad_lens_coefficients_and_points_are_refused():
    for k in (0.6, float("nan"), "0.1"):
        with pytest.raises(ConfigurationError, match="k1"):
            LensDistortion(k1=k)
    with pytest.raises(ConfigurationError, match="shape"):
        LensDistortion(-0.1).distort_points([1.0, 2.0, 3.0], CAM)
    with pytest.raises(ConfigurationError, match="finite"):
        LensDistortion(-0.1).undistort_points([[np.inf, 2.0]], CAM)


# --- the camera with a lens ---------------------------------------------------------------


def test_no_lens_is_one_form_and_the_pinhole_camera_is_unchanged():
    assert CameraIntrinsics(128, 128, lens=LensDistortion()) == CAM
    assert CameraIntrinsics(128, 128, lens=LensDistortion()).lens is None
    assert CAM.pinhole is CAM
    assert SCOPE.pinhole == CAM and SCOPE != CAM and hash(SCOPE) != hash(CAM)
    assert SCOPE.scaled(512, 512).lens == LENS
    assert SCOPE.scaled(512, 512).pinhole == CAM.scaled(512, 512)
    with pytest.raises(ConfigurationError, match="lens must be a LensDistortion"):
        CameraIntrinsics(128, 128, lens=(-0.1, 0.0))  # type: ignore[arg-type]


def test_without_a_lens_every_conversion_is_the_identity():
    uv = np.random.default_rng(0).uniform(0, 127, (50, 2))
    xy = CAM.pixels_to_features(uv)
    for out, given in (
        (CAM.undistort_pixels(uv), uv),
        (CAM.distort_pixels(uv), uv),
        (CAM.undistort_features(xy), xy),
        (CAM.distort_features(xy), xy),
    ):
        assert np.array_equal(out, given) and out is not given
    c, major, minor, angle = CAM.undistort_ellipse((10.0, 20.0), 8.0, 5.0, 0.3)
    assert c.tolist() == [10.0, 20.0] and (major, minor, angle) == (8.0, 5.0, 0.3)


def test_project_shows_points_through_the_lens_and_undistort_takes_them_back():
    rng = np.random.default_rng(1)
    p = np.c_[rng.uniform(-0.06, 0.06, (200, 2)), rng.uniform(0.08, 0.12, 200)]
    pinhole = CAM.project(p)
    seen = SCOPE.project(p)
    assert np.allclose(seen, LENS.distort_points(pinhole, CAM), atol=1e-12)
    assert np.abs(SCOPE.undistort_pixels(seen) - pinhole).max() < 1e-6
    # barrel distortion: what lies off the centre is seen nearer to it
    r_p = np.hypot(*(pinhole - [CAM.cx, CAM.cy]).T)
    r_s = np.hypot(*(seen - [CAM.cx, CAM.cy]).T)
    assert np.all(r_s[r_p > 5] < r_p[r_p > 5])
    xy = CAM.pixels_to_features(pinhole)
    assert np.abs(SCOPE.undistort_features(SCOPE.distort_features(xy)) - xy).max() < 1e-8
    # shapes (..., 2) are kept
    assert SCOPE.undistort_features(xy.reshape(10, 20, 2)).shape == (10, 20, 2)


@pytest.mark.parametrize("centre", [(100.0, 30.0), (64.0, 64.0), (20.0, 110.0)])
def test_an_undistorted_ellipse_is_that_of_the_undistorted_outline(centre):
    """A disc seen through the lens, undistorted, has the pinhole disc's centre and diameter."""
    t = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    pinhole_rim = np.c_[centre[0] + 7 * np.cos(t), centre[1] + 7 * np.sin(t)]  # 14 px disc
    seen_rim = SCOPE.distort_pixels(pinhole_rim)
    c_seen, major, minor, _ = polygon_ellipse(seen_rim)
    # the seen outline's major-axis direction, from its second moments
    d = seen_rim - seen_rim.mean(axis=0)
    w, v = np.linalg.eigh(d.T @ d)
    angle = math.atan2(v[1, 1], v[0, 1])
    c, major_u, minor_u, _ = SCOPE.undistort_ellipse(c_seen, major, minor, angle)
    assert np.linalg.norm(c - centre) < 0.01
    assert abs(major_u - 14.0) < 0.01 and abs(minor_u - 14.0) < 0.01
    if centre != (64.0, 64.0):
        assert major < 13.5  # the lens did shrink it: the test measures something
        # undistorting the centre alone misses the outline's centroid
        assert np.linalg.norm(SCOPE.undistort_pixels(c_seen) - centre) > 0.05


def test_an_affine_looking_ellipse_without_distortion_comes_back_exactly():
    barely = CameraIntrinsics(128, 128, lens=LensDistortion(1e-9))
    c, major, minor, angle = barely.undistort_ellipse((50.0, 60.0), 20.0, 10.0, 0.7)
    assert np.allclose(c, [50.0, 60.0], atol=1e-6)
    assert np.allclose([major, minor, angle], [20.0, 10.0, 0.7], atol=1e-6)


def test_bad_ellipses_are_refused():
    for args in (((1.0, 2.0), -1.0, 1.0, 0.0), ((1.0, 2.0), 1.0, 1.0, float("nan"))):
        with pytest.raises(ConfigurationError, match="ellipse"):
            SCOPE.undistort_ellipse(*args)
    with pytest.raises(ConfigurationError, match="shape"):
        SCOPE.undistort_pixels([1.0, 2.0, 3.0])


def test_the_camera_is_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        SCOPE.lens = None  # type: ignore[misc]
