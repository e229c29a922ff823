"""Ground-truth features against an independent projection."""

import gymnasium as gym
import numpy as np
import pytest

import lapctl  # noqa: F401
from lapctl.kinematics import CameraIntrinsics, LaparoscopeArm
from lapctl.sim.instrument import MARKER_DIAMETER_M, MARKER_OFFSET_M, InstrumentModel
from lapctl.sim.projection import polygon_ellipse, project_marker


def test_polygon_ellipse_exact_on_an_ellipse():
    t = np.linspace(0, 2 * np.pi, 2000, endpoint=False)
    a, b, ang = 20.0, 8.0, 0.3
    pts = np.stack([a * np.cos(t), b * np.sin(t)], 1) @ np.array(
        [[np.cos(ang), np.sin(ang)], [-np.sin(ang), np.cos(ang)]]
    ) + [50.0, 40.0]
    c, major, minor, area = polygon_ellipse(pts)
    np.testing.assert_allclose(c, [50, 40], atol=1e-9)
    assert major == pytest.approx(2 * a, rel=1e-4)
    assert minor == pytest.approx(2 * b, rel=1e-4)
    assert area == pytest.approx(np.pi * a * b, rel=1e-4)


def test_projection_matches_an_independent_pinhole():
    arm = LaparoscopeArm()
    cam = CameraIntrinsics(128, 128)
    inst = InstrumentModel()
    rng = np.random.default_rng(0)
    f = 64 / np.tan(np.deg2rad(35))
    for _ in range(20):
        q = rng.uniform(arm.lower * 0.3, arm.upper * 0.3)
        q[3] = rng.uniform(0.03, 0.08)
        T = arm.camera_pose(q)
        depth = rng.uniform(0.04, 0.09)
        lateral = rng.uniform(-0.3, 0.3, 2) * depth
        marker = T[:3, :3] @ np.array([*lateral, depth]) + T[:3, 3]
        T_i = inst.pose_from_marker(marker)
        pm = project_marker(T, inst.marker_rim(T_i), cam)
        # independent: the marker centre through a hand-written pinhole
        centre_world = T_i[:3, 3] + MARKER_OFFSET_M * T_i[:3, 2]
        pc = np.linalg.inv(T) @ np.append(centre_world, 1.0)
        u = f * pc[0] / pc[2] + 63.5
        v = f * pc[1] / pc[2] + 63.5
        # the projected ellipse's centroid differs from the centre's image by perspective only
        assert abs(pm.center_px[0] - u) < 1.0 and abs(pm.center_px[1] - v) < 1.0
        # the major axis of a tilted disc is its diameter seen at its depth, up to perspective
        assert pm.major_px == pytest.approx(f * MARKER_DIAMETER_M / pc[2], rel=0.08)
        np.testing.assert_allclose(pm.features[:2], [(u - 63.5) / 64, (v - 63.5) / 64], atol=0.02)


@pytest.mark.parametrize("image_size", [128, 512])
def test_env_ground_truth_near_projection(image_size):
    env = gym.make("lapctl/LapRecover-v0", image_size=image_size).unwrapped
    n_visible = 0
    for seed in range(12):
        _, info = env.reset(seed=seed)
        T = env.arm.camera_pose(info["q"])
        pm = project_marker(T, env.instrument.marker_rim(info["world_T_instrument"]), env.camera)
        if info["features_source"] == "projected":
            np.testing.assert_allclose(info["features"], pm.features)
        else:
            n_visible += 1
            # what the camera sees of the disc: within a few pixels of the whole disc
            assert np.linalg.norm(info["marker_center_px"] - pm.center_px) < 0.06 * image_size
            assert 0.85 < info["marker_major_px"] / pm.major_px < 1.35
    assert n_visible >= 6
    env.close()
