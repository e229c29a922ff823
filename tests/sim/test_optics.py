"""Endoscope optics on synthetic depth maps with known answers (lapctl.sim.optics)."""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest

from lapctl.camera import CameraIntrinsics, LensDistortion
from lapctl.errors import ConfigurationError
from lapctl.sim.optics import (
    EndoscopeOptics,
    depth_buffer_to_metric,
    depth_to_range,
    image_motion_px,
    incidence_cosine,
    metric_to_depth_buffer,
    motion_blur_kernel,
)

CAM = CameraIntrinsics(128, 128)
OFF = EndoscopeOptics.off()


def rays(cam):
    a = (np.arange(cam.width) - cam.cx) / cam.fx
    b = (np.arange(cam.height) - cam.cy) / cam.fy
    return np.meshgrid(a, b)


def sphere_depth(cam, range_m):
    """Depth along the axis of a sphere of radius ``range_m`` about the camera (cos = 1)."""
    a, b = rays(cam)
    return range_m / np.sqrt(1 + a * a + b * b)


def plane_depth(cam, normal, point):
    """Depth along the axis of the plane through ``point`` with unit ``normal``."""
    a, b = rays(cam)
    n = np.asarray(normal, dtype=float)
    return float(n @ point) / (n[0] * a + n[1] * b + n[2])


def buffer(z, cam=CAM):
    return metric_to_depth_buffer(z, cam.near_m, cam.far_m)


def light_only(**kwargs):
    """The tip light alone: no ambient, vignetting, lens, noise, blur or smoke."""
    return dataclasses.replace(OFF, light_gain=1.0, ambient=0.0, normal_smoothing=0.0, **kwargs)


def test_depth_buffer_conversion_matches_pybullets_render_of_a_plane():
    import pybullet as p

    cam = CameraIntrinsics(32, 32)
    client = p.connect(p.DIRECT)
    try:
        box = p.createVisualShape(p.GEOM_BOX, halfExtents=[1, 1, 0.001], physicsClientId=client)
        p.createMultiBody(0, -1, box, basePosition=[0, 0, -0.001], physicsClientId=client)
        view = p.computeViewMatrix([0, 0, 0.083], [0, 0, 0], [0, 1, 0], physicsClientId=client)
        proj = p.computeProjectionMatrixFOV(
            cam.fov_y_deg, 1.0, cam.near_m, cam.far_m, physicsClientId=client
        )
        _, _, _, depth, _ = p.getCameraImage(
            32, 32, view, proj, renderer=p.ER_TINY_RENDERER, physicsClientId=client
        )
    finally:
        p.disconnect(client)
    z = depth_buffer_to_metric(np.reshape(depth, (32, 32)), cam.near_m, cam.far_m)
    assert np.allclose(z, 0.083, atol=2e-4)  # a plane facing the camera: the same depth everywhere
    r = depth_to_range(z, cam)
    a, b = rays(cam)
    assert np.allclose(r, 0.083 * np.sqrt(1 + a * a + b * b), atol=3e-4)


def test_depth_buffer_round_trip_and_its_planes():
    z = np.array([0.002, 0.01, 0.07, 0.5, 1.0])
    b = metric_to_depth_buffer(z, 0.002, 1.0)
    assert b[0] == 0.0 and b[-1] == 1.0 and np.all(np.diff(b) > 0)
    assert np.allclose(depth_buffer_to_metric(b, 0.002, 1.0), z, rtol=1e-5)


def test_the_cosine_is_one_on_a_sphere_about_the_camera_and_z_over_r_on_a_facing_plane():
    assert np.allclose(incidence_cosine(sphere_depth(CAM, 0.08), CAM), 1.0, atol=1e-3)
    z = np.full((128, 128), 0.07)
    a, b = rays(CAM)
    assert np.allclose(incidence_cosine(z, CAM), 1 / np.sqrt(1 + a * a + b * b), atol=1e-6)


def test_the_cosine_of_a_tilted_plane_is_the_angle_of_its_normal_to_each_ray():
    tilt = math.radians(40)
    normal = np.array([math.sin(tilt), 0.0, -math.cos(tilt)])
    z = plane_depth(CAM, normal, [0, 0, 0.07])
    a, b = rays(CAM)
    expected = np.abs(normal[0] * a + normal[2]) / np.sqrt(1 + a * a + b * b)
    cos = incidence_cosine(z, CAM)
    assert math.isclose(cos[64, 64], math.cos(tilt), abs_tol=0.01)  # near the axis: the tilt
    assert np.allclose(cos[1:-1, 1:-1], expected[1:-1, 1:-1], atol=2e-4)  # central differences
    assert np.allclose(cos, expected, atol=1e-2)  # one-sided on the border


def test_a_depth_edge_does_not_tilt_the_normals_on_either_side_of_it():
    """An instrument-like step (a facing square at 5 cm before a facing wall at 10 cm)."""
    z = np.full((128, 128), 0.10)
    z[40:90, 30:80] = 0.05
    a, b = rays(CAM)
    facing = 1 / np.sqrt(1 + a * a + b * b)  # the cosine of a plane facing the camera
    cos = incidence_cosine(z, CAM)
    assert np.allclose(cos, facing, atol=1e-5)  # the pixels along the step included
    # smoothing then spreads only the two sides' own slopes (here none): still exact
    assert np.allclose(incidence_cosine(z, CAM, smoothing_px=2.0), facing, atol=1e-5)


@pytest.mark.parametrize("d1, d2", [(0.07, 0.14), (0.05, 0.09)])
def test_the_fall_off_between_two_depths_is_the_inverse_square(d1, d2):
    """At normal incidence (a sphere about the tip) the gain is (d_ref / d)^2 everywhere."""
    optics = light_only(reference_distance_m=d1)
    frame = np.full((128, 128, 3), 255, dtype=np.uint8)
    near = optics.apply(frame, buffer(sphere_depth(CAM, d1)), CAM).astype(float)
    far = optics.apply(frame, buffer(sphere_depth(CAM, d2)), CAM).astype(float)
    assert np.allclose(near, 255, atol=0.51)
    assert np.allclose(far, 255 * (d1 / d2) ** 2, atol=0.51)
    ratio = near.mean() / far.mean()
    assert ratio == pytest.approx((d2 / d1) ** 2, rel=0.01)
    # a facing plane's centre pixel: normal incidence, the same ratio
    c = (64, 64)
    near_c = optics.apply(frame, buffer(np.full((128, 128), d1)), CAM)[c].mean()
    far_c = optics.apply(frame, buffer(np.full((128, 128), d2)), CAM)[c].mean()
    assert near_c / far_c == pytest.approx((d2 / d1) ** 2, rel=0.015)


def test_retracting_the_scope_darkens_the_image_with_the_default_optics():
    frame = np.full((128, 128, 3), 180, dtype=np.uint8)
    means = [
        EndoscopeOptics()
        .apply(frame, buffer(np.full((128, 128), d)), CAM, rng=np.random.default_rng(0))
        .mean()
        for d in (0.05, 0.07, 0.10, 0.14)
    ]
    assert all(a > b for a, b in zip(means, means[1:], strict=False))


def test_a_view_of_a_frame_is_taken_as_the_frame():
    rng = np.random.default_rng(4)
    frame = rng.integers(0, 256, (128, 128, 3), dtype=np.uint8)
    depth = buffer(sphere_depth(CAM, 0.08))
    optics = EndoscopeOptics(smoke_density_per_m=5.0)
    bgr_view = frame[:, :, ::-1]
    assert np.array_equal(
        optics.apply(bgr_view, depth, CAM, rng=np.random.default_rng(1)),
        optics.apply(bgr_view.copy(), depth, CAM, rng=np.random.default_rng(1)),
    )


def test_off_returns_the_frame_unchanged():
    rng = np.random.default_rng(1)
    frame = rng.integers(0, 256, (128, 128, 3), dtype=np.uint8)
    out = OFF.apply(frame, buffer(sphere_depth(CAM, 0.07)), CAM)
    assert out is not frame and np.array_equal(out, frame)


def test_smoke_at_zero_density_is_the_identity_and_dense_smoke_tends_to_the_airlight():
    rng = np.random.default_rng(2)
    frame = rng.integers(0, 256, (128, 128, 3), dtype=np.uint8)
    depth = buffer(plane_depth(CAM, [0.3, 0.2, -0.93], [0, 0, 0.08]))
    assert np.array_equal(
        dataclasses.replace(OFF, smoke_density_per_m=0.0).apply(frame, depth, CAM), frame
    )
    air = (0.8, 0.7, 0.6)
    dense = dataclasses.replace(OFF, smoke_density_per_m=5000.0, smoke_color=air)
    assert np.abs(dense.apply(frame, depth, CAM).astype(float) - np.multiply(air, 255)).max() <= 0.5


def test_smoke_follows_single_scattering_at_a_known_distance():
    beta, d, air = 12.0, 0.09, np.array([0.9, 0.9, 0.9])
    frame = np.full((128, 128, 3), (200, 60, 40), dtype=np.uint8)
    out = dataclasses.replace(OFF, smoke_density_per_m=beta, smoke_color=tuple(air)).apply(
        frame, buffer(sphere_depth(CAM, d)), CAM
    )
    t = math.exp(-beta * d)
    expected = frame[0, 0] * t + 255 * air * (1 - t)
    assert np.abs(out.reshape(-1, 3) - expected).max() <= 0.51 + 0.2  # uint8 + float32 depth


def test_optics_with_a_distortion_that_folds_over_inside_the_image_are_refused():
    frame = np.zeros((128, 128, 3), dtype=np.uint8)
    with pytest.raises(ConfigurationError, match="folds over"):
        dataclasses.replace(OFF, distortion=LensDistortion(k1=-0.5)).apply(
            frame, buffer(np.full((128, 128), 0.07)), CAM
        )


def test_vignetting_leaves_the_centre_and_takes_s_from_the_corners():
    frame = np.full((129, 129, 3), 200, dtype=np.uint8)
    cam = CameraIntrinsics(129, 129)
    out = dataclasses.replace(OFF, vignetting=0.4).apply(
        frame, buffer(np.full((129, 129), 0.07), cam), cam
    )
    assert (out[64, 64] == 200).all()
    assert (out[0, 0] == 120).all() and (out[128, 128] == 120).all()  # 200 * (1 - 0.4)


def test_sensor_noise_is_seeded_and_of_the_set_size():
    frame = np.full((128, 128, 3), 128, dtype=np.uint8)
    depth = buffer(np.full((128, 128), 0.07))
    noisy = dataclasses.replace(OFF, noise_std=0.02)
    a = noisy.apply(frame, depth, CAM, rng=np.random.default_rng(7))
    b = noisy.apply(frame, depth, CAM, rng=np.random.default_rng(7))
    c = noisy.apply(frame, depth, CAM, rng=np.random.default_rng(8))
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert (a.astype(float) - 128).std() == pytest.approx(0.02 * 255, rel=0.05)
    wide = dataclasses.replace(OFF, noise_std=0.05).apply(
        frame, depth, CAM, rng=np.random.default_rng(9)
    )
    d = (wide.astype(float) - 128) / (0.05 * 255)  # in standard deviations
    assert np.mean(np.abs(d) < 1) == pytest.approx(0.683, abs=0.01)  # Gaussian
    assert np.mean(np.abs(d) < 2) == pytest.approx(0.954, abs=0.005)
    assert d.mean() == pytest.approx(0.0, abs=0.02)
    full = EndoscopeOptics(smoke_density_per_m=10.0)
    assert np.array_equal(
        full.apply(frame, depth, CAM, rng=np.random.default_rng(5), motion_px=(3, 1)),
        full.apply(frame, depth, CAM, rng=np.random.default_rng(5), motion_px=(3, 1)),
    )


def test_motion_blur_streaks_a_dot_along_the_motion():
    cam = CameraIntrinsics(65, 65)
    frame = np.zeros((65, 65, 3), dtype=np.uint8)
    frame[32, 32] = 255
    depth = buffer(np.full((65, 65), 0.07), cam)
    motion = np.array([12.0, 9.0])  # 15 px; half of it in the exposure: 7.5 px
    out = dataclasses.replace(OFF, exposure_fraction=0.5).apply(frame, depth, cam, motion_px=motion)
    w = out[..., 0].astype(float)
    m = cv2.moments(w)
    assert m["m10"] / m["m00"] == pytest.approx(32, abs=0.1)
    assert m["m01"] / m["m00"] == pytest.approx(32, abs=0.1)
    angle = 0.5 * math.atan2(2 * m["mu11"], m["mu20"] - m["mu02"])
    assert angle == pytest.approx(math.atan2(9, 12), abs=0.05)
    var_along = (m["mu20"] + m["mu02"]) / m["m00"]
    assert math.sqrt(12 * var_along) == pytest.approx(7.5, rel=0.15)  # a uniform segment
    assert np.array_equal(
        dataclasses.replace(OFF, exposure_fraction=0.5).apply(
            frame, depth, cam, motion_px=(0.4, 0)
        ),
        frame,
    )


def test_the_blur_kernel_is_normalised_and_as_long_as_the_motion():
    for motion in ([5.0, 0.0], [0.0, -7.0], [3.0, 4.0]):
        k = motion_blur_kernel(motion)
        assert k.shape[0] % 2 == 1 and k.sum() == pytest.approx(1.0)
        m = cv2.moments(k)
        assert math.sqrt(12 * (m["mu20"] + m["mu02"]) / m["m00"]) == pytest.approx(
            np.hypot(*motion), rel=0.15
        )
    assert motion_blur_kernel([0.2, 0.1]).shape == (1, 1)


def test_image_motion_of_a_sideways_step_is_f_times_the_step_over_the_depth():
    before, after = np.eye(4), np.eye(4)
    after[1, 3] = 0.002
    motion = image_motion_px(CAM, before, after, 0.08)
    assert motion == pytest.approx([0.0, -CAM.fy * 0.002 / 0.08])
    roll = np.eye(4)
    roll[:2, :2] = [[0.0, -1.0], [1.0, 0.0]]
    assert image_motion_px(CAM, before, roll, 0.08) == pytest.approx([0.0, 0.0], abs=1e-12)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"smoke_density_per_m": -1.0}, "smoke_density_per_m"),
        ({"smoke_density_per_m": float("nan")}, "smoke_density_per_m"),
        ({"light_gain": -0.1}, "light_gain"),
        ({"reference_distance_m": 0.0}, "reference_distance_m"),
        ({"ambient": 1.5}, "ambient"),
        ({"vignetting": True}, "vignetting"),
        ({"noise_std": -0.01}, "noise_std"),
        ({"smoke_color": (1.2, 0.5, 0.5)}, "smoke_color"),
        ({"smoke_color": (0.5, 0.5)}, "smoke_color"),
        ({"distortion": (-0.1, 0.0)}, "LensDistortion"),
        ({"exposure_fraction": 2.0}, "exposure_fraction"),
    ],
)
def test_bad_parameters_are_refused(kwargs, match):
    with pytest.raises(ConfigurationError, match=match):
        EndoscopeOptics(**kwargs)


def test_bad_frames_depths_and_motions_are_refused():
    optics = EndoscopeOptics()
    rng = np.random.default_rng(0)
    frame = np.zeros((128, 128, 3), dtype=np.uint8)
    depth = buffer(np.full((128, 128), 0.07))
    cases = [
        (frame[:, :64], depth, {"rng": rng}, "shape"),
        (frame.astype(float), depth, {"rng": rng}, "uint8"),
        (frame[..., 0], depth, {"rng": rng}, "shape"),
        (frame, depth[:64], {"rng": rng}, "shape"),
        (frame, np.where(np.eye(128, dtype=bool), np.nan, depth), {"rng": rng}, "finite"),
        (frame, depth + 2.0, {"rng": rng}, r"\[0, 1\]"),
        (frame, depth, {}, "rng"),
        (frame, depth, {"rng": 0}, "rng"),
        (frame, depth, {"rng": rng, "motion_px": (1e4, 0)}, "blur length"),
        (frame, depth, {"rng": rng, "motion_px": (np.nan, 0)}, "motion_px"),
        (frame, depth, {"rng": rng, "motion_px": (1, 2, 3)}, "motion_px"),
    ]
    for rgb, d, kwargs, match in cases:
        with pytest.raises(ConfigurationError, match=match):
            optics.apply(rgb, d, CAM, **kwargs)
    with pytest.raises(ConfigurationError, match="near_m"):
        depth_buffer_to_metric(depth, 0.1, 0.01)
    with pytest.raises(ConfigurationError, match="within"):
        metric_to_depth_buffer([0.001], 0.002, 1.0)
    with pytest.raises(ConfigurationError, match="depth_m"):
        image_motion_px(CAM, np.eye(4), np.eye(4), -0.1)
    with pytest.raises(ConfigurationError, match="4x4"):
        image_motion_px(CAM, np.eye(3), np.eye(4), 0.1)


def test_a_camera_with_the_optics_lens_gives_the_same_frame_and_another_lens_is_refused():
    optics = EndoscopeOptics()
    rng = np.random.default_rng(5)
    frame = rng.integers(0, 256, (128, 128, 3), dtype=np.uint8)
    depth = buffer(sphere_depth(CAM, 0.08))
    scope = CameraIntrinsics(128, 128, lens=optics.distortion)
    a = optics.apply(frame, depth, CAM, rng=np.random.default_rng(1))
    b = optics.apply(frame, depth, scope, rng=np.random.default_rng(1))
    assert np.array_equal(a, b)
    other = CameraIntrinsics(128, 128, lens=LensDistortion(-0.05))
    with pytest.raises(ConfigurationError, match="one calibration"):
        optics.apply(frame, depth, other, rng=np.random.default_rng(1))
    with pytest.raises(ConfigurationError, match="CameraIntrinsics"):
        optics.apply(frame, depth, (128, 128), rng=np.random.default_rng(1))
