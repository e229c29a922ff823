"""make_arm: every arm and scope angle, Pinocchio against PyBullet, the oblique axis, bad input."""

import numpy as np
import pinocchio as pin
import pybullet as p
import pytest

from lapctl.assets import ARM_URDF
from lapctl.assets.urdf_builder import cached_urdf, laparoscope_arm_urdf
from lapctl.errors import ConfigurationError, JointLimitError, KinematicsError, LapctlError
from lapctl.kinematics import (
    ARM_NAMES,
    SCOPE_ANGLES_DEG,
    LaparoscopeArm,
    SerialArm,
    make_arm,
)

CASES = [(name, angle) for name in ARM_NAMES for angle in SCOPE_ANGLES_DEG]


@pytest.fixture(scope="module")
def arms():
    return {case: make_arm(*case) for case in CASES}


@pytest.fixture(scope="module")
def bullet():
    cid = p.connect(p.DIRECT)
    yield cid
    p.disconnect(cid)


def _rotation_angle(R):
    return float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))


@pytest.mark.parametrize("case", CASES, ids=[f"{n}-{a}" for n, a in CASES])
def test_pybullet_reproduces_the_camera_pose(arms, bullet, case):
    arm = arms[case]
    body = p.loadURDF(str(arm.urdf_path), useFixedBase=True, physicsClientId=bullet)
    joints, links = {}, {}
    for j in range(p.getNumJoints(body, physicsClientId=bullet)):
        info = p.getJointInfo(body, j, physicsClientId=bullet)
        joints[info[1].decode()] = j
        links[info[12].decode()] = j
    if isinstance(arm, LaparoscopeArm):
        for name, value in arm.setup_joint_values.items():
            p.resetJointState(body, joints[name], value, physicsClientId=bullet)
    rng = np.random.default_rng(11)
    for q in [arm.home(), *rng.uniform(arm.lower, arm.upper, size=(15, arm.n_active))]:
        for name, value in zip(arm.active_joint_names, q, strict=True):
            p.resetJointState(body, joints[name], float(value), physicsClientId=bullet)
        state = p.getLinkState(
            body, links["camera_optical"], computeForwardKinematics=True, physicsClientId=bullet
        )
        R_pb = np.array(p.getMatrixFromQuaternion(state[5])).reshape(3, 3)
        T = arm.camera_pose(q)
        assert np.linalg.norm(np.array(state[4]) - T[:3, 3]) <= 1e-6
        assert _rotation_angle(R_pb.T @ T[:3, :3]) <= 1e-6
    p.removeBody(body, physicsClientId=bullet)


@pytest.mark.parametrize("case", CASES, ids=[f"{n}-{a}" for n, a in CASES])
def test_the_optical_axis_leans_from_the_shaft_by_the_scope_angle(arms, case):
    arm = arms[case]
    rng = np.random.default_rng(3)
    for q in [arm.home(), *rng.uniform(arm.lower, arm.upper, size=(5, arm.n_active))]:
        view, shaft = arm.camera_pose(q)[:3, 2], arm.shaft_pose(q)[:3, 2]
        angle = np.degrees(np.arctan2(np.linalg.norm(np.cross(view, shaft)), view @ shaft))
        assert abs(angle - case[1]) < 1e-9
        np.testing.assert_allclose(arm.camera_pose(q)[:3, 3], arm.shaft_pose(q)[:3, 3], atol=1e-12)


@pytest.mark.parametrize("case", CASES, ids=[f"{n}-{a}" for n, a in CASES])
def test_home_holds_the_scope_through_the_trocar_at_the_lapctl_home(arms, case):
    arm = arms[case]
    ref = LaparoscopeArm(scope_angle_deg=case[1])
    q = arm.home()
    assert arm.within_limits(q)
    np.testing.assert_allclose(arm.rcm_point, [0.0, 0.0, 0.15], atol=1e-12)
    assert arm.rcm_error(q) < 1e-9
    np.testing.assert_allclose(arm.camera_pose(q), ref.camera_pose(ref.home()), atol=1e-9)
    np.testing.assert_allclose(arm.camera_pose(q)[:3, 3], [0.0, 0.0, 0.10], atol=1e-9)
    assert arm.velocity_limits.shape == (arm.n_active,) and (arm.velocity_limits > 0).all()


@pytest.mark.parametrize("name", ["lbr-iiwa", "panda"])
def test_serial_camera_jacobian_matches_finite_differences(arms, name):
    arm = arms[(name, 30)]
    rng = np.random.default_rng(5)
    q = arm.home() + rng.uniform(-0.2, 0.2, arm.n_active)
    T0, J = arm.camera_pose_and_jacobian(q)
    np.testing.assert_allclose(J, arm.camera_jacobian(q), atol=1e-12)
    h = 1e-6
    for i in range(arm.n_active):
        e = np.zeros(arm.n_active)
        e[i] = h
        Tp, Tm = pin.SE3(arm.camera_pose(q + e)), pin.SE3(arm.camera_pose(q - e))
        fd = (pin.log6(pin.SE3(T0).actInv(Tp)).vector - pin.log6(pin.SE3(T0).actInv(Tm)).vector) / (
            2 * h
        )
        np.testing.assert_allclose(J[:, i], fd, atol=1e-6)


def test_lapctl_8_at_zero_degrees_is_the_packaged_arm():
    assert laparoscope_arm_urdf(0) == ARM_URDF
    arm, default = make_arm("lapctl-8"), LaparoscopeArm()
    assert arm.urdf_path == default.urdf_path == ARM_URDF
    q = np.array([0.3, -0.2, 0.5, 0.12])
    assert np.array_equal(arm.camera_pose(q), default.camera_pose(q))
    assert np.array_equal(arm.camera_jacobian(q), default.camera_jacobian(q))


def test_generated_urdfs_are_cached_by_content():
    a, b = laparoscope_arm_urdf(30), laparoscope_arm_urdf(30)
    assert a == b and a != laparoscope_arm_urdf(45) and a.is_file()
    assert cached_urdf("<robot name='t1'/>", "t") != cached_urdf("<robot name='t2'/>", "t")
    iiwa = make_arm("lbr-iiwa")
    assert "package://" not in iiwa.urdf_path.read_text()


@pytest.mark.parametrize(
    "call, error, message",
    [
        (
            lambda: make_arm("ur5"),
            ConfigurationError,
            "unknown arm 'ur5'; allowed: lapctl-8, lbr-iiwa, panda",
        ),
        (lambda: make_arm(None), ConfigurationError, "unknown arm None"),
        (
            lambda: make_arm("panda", scope_angle_deg=20),
            ConfigurationError,
            "must be one of 0, 30, 45",
        ),
        (lambda: make_arm("lapctl-8", scope_angle_deg="30"), ConfigurationError, "must be one of"),
        (lambda: make_arm("lbr-iiwa", scope_angle_deg=True), ConfigurationError, "must be one of"),
        (lambda: LaparoscopeArm(scope_angle_deg=60), ConfigurationError, "must be one of"),
        (lambda: LaparoscopeArm(ARM_URDF, scope_angle_deg=30), KinematicsError, "not both"),
        (lambda: SerialArm("panda"), KinematicsError, "spec must be an ArmSpec"),
    ],
)
def test_bad_arm_arguments(call, error, message):
    with pytest.raises(error, match=message):
        call()


@pytest.mark.parametrize("name", ["lbr-iiwa", "panda"])
def test_bad_configurations_are_clear_errors(arms, name):
    arm = arms[(name, 0)]
    for bad, message in (
        (np.zeros(4), r"shape \(7,\)"),
        ([np.nan] * 7, "must be finite"),
        ("abcdefg", "numeric vector"),
    ):
        with pytest.raises(KinematicsError, match=message):
            arm.camera_pose(bad)
    q = arm.home()
    q[0] = arm.upper[0] + 0.5
    with pytest.raises(JointLimitError, match=arm.active_joint_names[0]):
        arm.check_within_limits(q)
    assert not arm.within_limits(q)
    with pytest.raises(LapctlError, match="scope coordinates"):
        arm.scope_pose([0.0, 0.0, 0.0, 0.5])


def test_the_scope_collision_model_follows_the_shaft_of_an_oblique_scope():
    from lapctl.kinematics import CollisionModel

    for angle in SCOPE_ANGLES_DEG:
        arm = make_arm("lapctl-8", scope_angle_deg=angle)
        # The shaft is vertical at home whatever the view: the tip is 0.10 m up, radius 5 mm.
        assert abs(CollisionModel(arm).scope_to_tissue(arm.home()) - 0.10) < 1e-9
    iiwa = make_arm("lbr-iiwa", scope_angle_deg=45)
    assert abs(CollisionModel(iiwa).scope_to_tissue(iiwa.home()) - 0.10) < 1e-9


def test_lapctl_8_shaft_is_its_zero_degree_camera_bit_for_bit():
    arm = LaparoscopeArm()
    for q in np.random.default_rng(0).uniform(arm.lower, arm.upper, (50, 4)):
        assert np.array_equal(arm.shaft_pose(q), arm.camera_pose(q))
