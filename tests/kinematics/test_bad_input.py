"""Bad arguments to the kinematics module are LapctlErrors, not Boost, numpy or coal errors."""

import numpy as np
import pytest

from lapctl.camera import CameraIntrinsics
from lapctl.errors import ConfigurationError, KinematicsError
from lapctl.kinematics.arm import LaparoscopeArm
from lapctl.kinematics.collision import CollisionModel

ARM = LaparoscopeArm()


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda: LaparoscopeArm(123), "urdf_path must be a path"),
        (lambda: LaparoscopeArm(setup_joint_values={"joint1": "abc"}), "must be a number"),
        (lambda: LaparoscopeArm(home_q="abcd"), "home_q must be 4 numbers"),
        (lambda: ARM.frame_pose(ARM.home(), None), "unknown frame None"),
        (lambda: ARM.within_limits(ARM.home(), tol="a"), "tol must be"),
        (lambda: ARM.within_limits(ARM.home(), tol=float("nan")), "tol must be"),
        (lambda: CollisionModel(ARM, scope_radius_m="a"), "scope_radius_m must be a number"),
        (lambda: CollisionModel(None), "arm must be a LaparoscopeArm"),
        (lambda: CollisionModel(ARM, tissue_height_m=float("nan")), "tissue_height_m"),
    ],
)
def test_kinematics_errors(call, message):
    with pytest.raises(KinematicsError, match=message):
        call()


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda: CameraIntrinsics(near_m=None), "near_m must be a number"),
        (lambda: CameraIntrinsics(far_m=float("inf")), "near_m < far_m"),
        (lambda: CameraIntrinsics().pixels_to_features(3.0), r"shape \(\.\.\., 2\)"),
        (lambda: CameraIntrinsics().pixels_to_features([1, 2, 3]), r"shape \(\.\.\., 2\)"),
        (lambda: CameraIntrinsics().features_to_pixels("ab"), "must be numbers"),
        (lambda: CameraIntrinsics().project("abc"), "must be numbers"),
        (lambda: CameraIntrinsics().project([[np.nan, 0.0, 1.0]]), "finite"),
    ],
)
def test_camera_errors(call, message):
    with pytest.raises(ConfigurationError, match=message):
        call()


def test_good_calls_still_work():
    cam = CameraIntrinsics()
    np.testing.assert_allclose(cam.pixels_to_features([[63.5, 63.5]]), [[0.0, 0.0]])
    np.testing.assert_allclose(
        cam.features_to_pixels(cam.pixels_to_features([10.0, 20.0])), [10, 20]
    )
    assert ARM.within_limits(ARM.home(), tol=0) and ARM.within_limits(
        ARM.home(), tol=np.float64(0.1)
    )
    assert CollisionModel(ARM, tissue_height_m=np.float64(0.01)).tissue_height_m == 0.01


def test_a_pose_with_a_wrong_bottom_row_and_bad_tracker_shapes_are_refused():
    from lapctl.errors import VisionError
    from lapctl.kinematics.collision import _check_pose
    from lapctl.vision import CamShiftTracker, marker_color_model

    T = np.eye(4)
    T[3, 0] = 0.5
    with pytest.raises(KinematicsError, match="bottom row"):
        _check_pose(T, "world_T_x")
    frame = np.zeros((32, 32, 3), np.uint8)
    frame[8:20, 8:20] = (0, 255, 0)
    model = marker_color_model(frame, (8, 8, 12, 12))
    for shape in ((-1, 128), (10**10, 10**10)):
        with pytest.raises(VisionError, match="frame_shape"):
            CamShiftTracker(model, shape)


def test_complex_and_boolean_joint_vectors_are_refused_not_truncated():
    # numpy casts a complex vector to floats by dropping the imaginary part (only a
    # ComplexWarning) and reads True as 1: the pose of another q came back
    q = ARM.home()
    for bad in (q + 0.5j, np.array([True, False, True, False])):
        with pytest.raises(KinematicsError, match="q must be real numbers"):
            ARM.camera_pose(bad)
    with pytest.raises(KinematicsError, match="numeric vector"):
        ARM.camera_pose([None, "a", 0, 0])


def test_horizon_refuses_a_non_rigid_pose_and_a_bad_jacobian():
    from lapctl.kinematics import horizon_error_deg, horizon_jacobian

    up = [0.0, -1.0, 0.0]
    with pytest.raises(KinematicsError, match="rotation block"):
        horizon_error_deg(np.diag([2.0, 2.0, 2.0, 1.0]), [1.0, -1.0, 0.0])  # was 45.0
    with pytest.raises(KinematicsError, match="4x4 numeric matrix"):
        horizon_error_deg("abc", up)  # was numpy's ValueError
    for J in (np.zeros((3, 4)), np.zeros(4), np.full((6, 4), np.nan), "abc"):
        with pytest.raises(KinematicsError, match="camera_jacobian"):
            horizon_jacobian(np.eye(4), J, up)  # was a matmul error or NaNs
    assert horizon_jacobian(np.eye(4), np.eye(6)[:, :4], up).tolist() == [0.0, 0.0, 0.0, 0.0]


def test_the_follower_refuses_a_non_rigid_target_and_bad_constraints():
    from lapctl.kinematics import RcmFollower, make_arm

    arm = make_arm("lbr-iiwa")
    follower = RcmFollower(arm)
    T = arm.scope_pose(arm.scope_home())
    bottom = T.copy()
    bottom[3] = [1.0, 2.0, 3.0, 4.0]  # Pinocchio read only the top rows
    for bad, message in (
        (np.diag([2.0, 2.0, 2.0, 1.0]) @ T, "rotation block"),
        (bottom, "bottom row"),
        ("abc", "4x4 numeric matrix"),
    ):
        with pytest.raises(KinematicsError, match=message):
            follower.qp_step(arm.home(), bad)
    assert np.abs(follower.qp_step(arm.home(), T)).max() < 1e-8
    for constraints in ([1], "ab", 3):  # [1] failed at the first step with AttributeError
        with pytest.raises(KinematicsError, match="constraints must be"):
            RcmFollower(arm, constraints=constraints)
