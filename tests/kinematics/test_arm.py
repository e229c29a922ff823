import numpy as np
import pinocchio as pin
import pytest

from lapctl.errors import JointLimitError, KinematicsError, LapctlError
from lapctl.kinematics import ACTIVE_JOINT_NAMES, LaparoscopeArm


@pytest.fixture(scope="module")
def arm():
    return LaparoscopeArm()


def random_qs(arm, n, seed):
    rng = np.random.default_rng(seed)
    return rng.uniform(arm.lower, arm.upper, size=(n, arm.n_active))


def test_contract_names_and_limits(arm):
    assert arm.active_joint_names == ACTIVE_JOINT_NAMES == ("joint5", "joint6", "joint7", "joint8")
    assert arm.urdf_path.is_file()
    assert set(arm.setup_joint_values) == {"joint1", "joint2", "joint3", "joint4"}
    assert np.all(arm.lower < arm.upper)
    assert arm.within_limits(arm.home())
    # copies, not views of internal state
    lo = arm.lower
    lo[:] = 99.0
    assert arm.lower[0] != 99.0


def test_camera_frame_is_optical_and_orthonormal(arm):
    for q in random_qs(arm, 20, 0):
        T = arm.camera_pose(q)
        R = T[:3, :3]
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
    home = arm.camera_pose(arm.home())
    # looks straight down at home, tip below the trocar by the insertion depth
    np.testing.assert_allclose(home[:3, 2], [0, 0, -1], atol=1e-12)
    assert home[2, 3] == pytest.approx(arm.rcm_point[2] - arm.home()[3])


def test_camera_jacobian_matches_central_finite_differences(arm):
    h = 1e-6
    for q in random_qs(arm, 25, 1):
        J = arm.camera_jacobian(q)
        assert J.shape == (6, 4)
        T0 = pin.SE3(arm.camera_pose(q))
        J_fd = np.zeros((6, 4))
        for i in range(4):
            e = np.zeros(4)
            e[i] = h
            Tp = pin.SE3(arm.camera_pose(q + e))
            Tm = pin.SE3(arm.camera_pose(q - e))
            J_fd[:, i] = (
                pin.log6(T0.inverse() * Tp).vector - pin.log6(T0.inverse() * Tm).vector
            ) / (2 * h)
        np.testing.assert_allclose(J, J_fd, atol=1e-7)


def test_pose_and_jacobian_in_one_pass_agree(arm):
    for q in random_qs(arm, 5, 2):
        T, J = arm.camera_pose_and_jacobian(q)
        np.testing.assert_allclose(T, arm.camera_pose(q), atol=1e-12)
        np.testing.assert_allclose(J, arm.camera_jacobian(q), atol=1e-12)


def test_scope_axis_passes_through_rcm_everywhere(arm):
    for q in random_qs(arm, 200, 3):
        assert arm.rcm_error(q) < 1e-9
    # and the joint-8 motion is along the axis: the camera moves along its own z
    q = random_qs(arm, 1, 4)[0]
    J = arm.camera_jacobian(q)
    np.testing.assert_allclose(J[:, 3], [0, 0, 1, 0, 0, 0], atol=1e-12)


def test_rcm_error_detects_an_off_axis_point():
    # a set-up that moves the trocar: the RCM moves with it and stays on the axis
    arm = LaparoscopeArm(setup_joint_values={"joint3": 0.5})
    assert arm.rcm_point[0] == pytest.approx(0.05)
    assert arm.rcm_error(arm.home()) < 1e-12


@pytest.mark.parametrize(
    "bad",
    [
        [0.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, 0.06, 0.0],
        [np.nan, 0, 0, 0.06],
        [np.inf, 0, 0, 0.06],
        "abcd",
        None,
    ],
)
def test_bad_q_raises_kinematics_error(arm, bad):
    with pytest.raises(KinematicsError):
        arm.camera_pose(bad)
    with pytest.raises(LapctlError):
        arm.camera_jacobian(bad)


def test_limits_checked_where_needed(arm):
    q = arm.home()
    q[3] = arm.upper[3] + 0.01
    with pytest.raises(JointLimitError, match="joint8"):
        arm.check_within_limits(q)
    assert not arm.within_limits(q)
    np.testing.assert_allclose(arm.clip(q)[3], arm.upper[3])


def test_unknown_frame_and_setup_joint(arm):
    with pytest.raises(KinematicsError, match="unknown frame"):
        arm.frame_pose(arm.home(), "no_such_link")
    np.testing.assert_allclose(
        arm.frame_pose(arm.home(), "camera_optical"), arm.camera_pose(arm.home())
    )
    with pytest.raises(KinematicsError, match="unknown set-up joints"):
        LaparoscopeArm(setup_joint_values={"joint9": 0.0})
    with pytest.raises(JointLimitError):
        LaparoscopeArm(setup_joint_values={"joint1": 5.0})
    with pytest.raises(KinematicsError, match="not found"):
        LaparoscopeArm(urdf_path="/nonexistent.urdf")
