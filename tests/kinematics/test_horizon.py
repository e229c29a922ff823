"""The horizon error on hand-made poses, its Jacobian against finite differences."""

import numpy as np
import pytest

from lapctl.errors import KinematicsError
from lapctl.kinematics import (
    LaparoscopeArm,
    horizon_error_deg,
    horizon_error_rad,
    horizon_jacobian,
    horizon_reference_up,
)


def _pose(R, t=(0.0, 0.0, 0.0)):
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def _rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rot_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def test_hand_made_poses():
    up = np.array([0.0, -1.0, 0.0])  # the image up (-y) of the identity camera
    assert horizon_error_deg(_pose(np.eye(3)), up) == 0.0
    # the camera turned about its optical axis by +30 deg: the world's up is seen turned -30 deg
    assert horizon_error_deg(_pose(_rot_z(np.deg2rad(30.0))), up) == pytest.approx(-30.0)
    assert horizon_error_deg(_pose(_rot_z(np.deg2rad(-100.0))), up) == pytest.approx(100.0)
    # a reference up towards the image's right is +90
    assert horizon_error_deg(_pose(np.eye(3)), [1.0, 0.0, 0.0]) == pytest.approx(90.0)
    # tilting the camera about its x axis does not turn the horizon; the translation never does
    assert horizon_error_deg(_pose(_rot_x(0.7), (1.0, 2.0, 3.0)), up) == pytest.approx(0.0)
    # the length of the reference does not matter
    assert horizon_error_deg(_pose(np.eye(3)), [2.0, -2.0, 0.0]) == pytest.approx(45.0)


def test_undefined_along_the_optical_axis_and_bad_input():
    assert np.isnan(horizon_error_rad(np.eye(4), [0.0, 0.0, 1.0]))
    assert not np.any(horizon_jacobian(np.eye(4), np.ones((6, 4)), [0.0, 0.0, 1.0]))
    with pytest.raises(KinematicsError, match="reference_up"):
        horizon_error_deg(np.eye(4), [0.0, 0.0, 0.0])
    with pytest.raises(KinematicsError, match="world_T_camera"):
        horizon_error_deg(np.eye(3), [0.0, 1.0, 0.0])
    with pytest.raises(KinematicsError, match="ScopeArm"):
        horizon_reference_up("lapctl-8")


@pytest.mark.parametrize("angle", [0, 30, 45])
def test_zero_at_home_and_roll(angle):
    arm = LaparoscopeArm(scope_angle_deg=angle)
    up = horizon_reference_up(arm)
    q = arm.home()
    assert horizon_error_deg(arm.camera_pose(q), up) == pytest.approx(0.0, abs=1e-9)
    q[2] = np.deg2rad(5.0)
    h = horizon_error_deg(arm.camera_pose(q), up)
    assert h < 0 and (h == pytest.approx(-5.0) if angle == 0 else abs(h) > 3.0)


@pytest.mark.parametrize("angle", [0, 30])
def test_jacobian_matches_finite_differences(angle):
    arm = LaparoscopeArm(scope_angle_deg=angle)
    up = horizon_reference_up(arm)
    rng = np.random.default_rng(angle)
    eps = 1e-6
    for _ in range(5):
        q = rng.uniform(0.5 * arm.lower, 0.5 * arm.upper)
        q[3] = 0.08
        T, J = arm.camera_pose_and_jacobian(q)
        g = horizon_jacobian(T, J, up)
        fd = [
            (
                horizon_error_rad(arm.camera_pose(q + e), up)
                - horizon_error_rad(arm.camera_pose(q - e), up)
            )
            / (2 * eps)
            for e in np.eye(4) * eps
        ]
        np.testing.assert_allclose(g, fd, atol=1e-7)
