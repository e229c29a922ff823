"""Interaction matrix and L·J against finite differences of the projection."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from lapctl.errors import ConfigurationError
from lapctl.kinematics import CameraIntrinsics, LaparoscopeArm
from lapctl.policies.ibvs.controller import IBVSController
from lapctl.policies.ibvs.interaction import MARKER_DIAMETER_M, FeatureInteraction

CAM = CameraIntrinsics(128, 128)


def features_of_point(p_cam: np.ndarray, cam: CameraIntrinsics = CAM) -> np.ndarray:
    """(x, y, log size) of a disc of diameter D centred at p_cam (optical frame), by projection."""
    uv = cam.project(p_cam[None, :])[0]
    x, y = cam.pixels_to_features(uv)
    size = cam.fx * MARKER_DIAMETER_M / (cam.width * p_cam[2])
    return np.array([x, y, np.log(size)])


def test_depth_from_size_inverts_projection() -> None:
    fi = FeatureInteraction(CAM)
    for z in (0.03, 0.057, 0.12):
        s = features_of_point(np.array([0.01, -0.005, z]))
        assert fi.depth_m(float(np.exp(s[2]))) == pytest.approx(z, rel=1e-12)
    # size0 = 0.15 at 128 px <=> about 57 mm (the env's convention)
    assert fi.depth_m(0.15) == pytest.approx(0.0571, abs=2e-4)


@pytest.mark.parametrize("seed", range(5))
def test_interaction_matrix_matches_finite_differences(seed: int) -> None:
    rng = np.random.default_rng(seed)
    fi = FeatureInteraction(CAM)
    p_cam = np.array([*rng.uniform(-0.03, 0.03, 2), rng.uniform(0.03, 0.1)])
    s0 = features_of_point(p_cam)
    size = float(np.exp(s0[2]))
    L = fi.matrix([s0[0], s0[1], size])
    h = 1e-6
    for k in range(6):
        twist = np.zeros(6)
        twist[k] = h
        # Move the camera by the twist (camera frame); the point is fixed in the world.
        c_T_c1 = pin.exp6(pin.Motion(twist[:3], twist[3:])).homogeneous
        p1 = np.linalg.solve(c_T_c1, np.append(p_cam, 1.0))[:3]
        fd = (features_of_point(p1) - s0) / h
        np.testing.assert_allclose(L[:, k], fd, rtol=1e-4, atol=1e-4)


def test_interaction_matrix_rejects_bad_features() -> None:
    fi = FeatureInteraction(CAM)
    with pytest.raises(ConfigurationError):
        fi.matrix([0.0, 0.0, 0.0])
    with pytest.raises(ConfigurationError):
        fi.matrix([0.0, np.nan, 0.1])
    with pytest.raises(ConfigurationError):
        FeatureInteraction(CAM, marker_diameter_m=-1.0)


@pytest.mark.parametrize("seed", range(5))
def test_task_jacobian_matches_finite_differences_through_camera_pose(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    arm = LaparoscopeArm()
    ctrl = IBVSController(arm)
    q = np.array([*rng.uniform(-0.4, 0.4, 2), rng.uniform(-1.0, 1.0), rng.uniform(0.04, 0.09)])
    T = arm.camera_pose(q)
    p_world = T[:3, :3] @ np.array([*rng.uniform(-0.02, 0.02, 2), 0.06]) + T[:3, 3]

    def s_of(qq: np.ndarray) -> np.ndarray:
        Tq = arm.camera_pose(qq)
        return features_of_point(Tq[:3, :3].T @ (p_world - Tq[:3, 3]))

    s0 = s_of(q)
    LJ = ctrl.task_jacobian(q, [s0[0], s0[1], np.exp(s0[2])])
    h = 1e-7
    fd = np.column_stack([(s_of(q + h * e) - s_of(q - h * e)) / (2 * h) for e in np.eye(4)])
    np.testing.assert_allclose(LJ, fd, rtol=1e-5, atol=1e-5)
    # The controller's own hot-path forward pass gives the same L J.
    sol = ctrl.solve(q, [s0[0], s0[1], np.exp(s0[2])], [0.0, 0.0, 0.15])
    np.testing.assert_allclose(sol.task_jacobian, LJ, atol=1e-12)
