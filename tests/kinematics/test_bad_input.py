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
