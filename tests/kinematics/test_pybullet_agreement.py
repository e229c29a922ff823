"""The sim and the controllers share one geometry: PyBullet reproduces Pinocchio."""

import numpy as np
import pybullet as p
import pytest

from lapctl.kinematics import LaparoscopeArm


@pytest.fixture(scope="module")
def bullet():
    cid = p.connect(p.DIRECT)
    yield cid
    p.disconnect(cid)


def _joint_and_link_maps(body, cid):
    joints, links = {}, {}
    for j in range(p.getNumJoints(body, physicsClientId=cid)):
        info = p.getJointInfo(body, j, physicsClientId=cid)
        joints[info[1].decode()] = j
        links[info[12].decode()] = j
    return joints, links


def _rotation_angle(R):
    return float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))


def test_pybullet_camera_pose_matches_pinocchio(bullet):
    arm = LaparoscopeArm()
    body = p.loadURDF(str(arm.urdf_path), useFixedBase=True, physicsClientId=bullet)
    joints, links = _joint_and_link_maps(body, bullet)
    for name, value in arm.setup_joint_values.items():
        p.resetJointState(body, joints[name], value, physicsClientId=bullet)
    cam = links["camera_optical"]
    rng = np.random.default_rng(7)
    for q in rng.uniform(arm.lower, arm.upper, size=(30, 4)):
        for name, value in zip(arm.active_joint_names, q, strict=True):
            p.resetJointState(body, joints[name], float(value), physicsClientId=bullet)
        state = p.getLinkState(body, cam, computeForwardKinematics=True, physicsClientId=bullet)
        pos = np.array(state[4])
        R_pb = np.array(p.getMatrixFromQuaternion(state[5])).reshape(3, 3)
        T = arm.camera_pose(q)
        assert np.linalg.norm(pos - T[:3, 3]) < 1e-6
        assert _rotation_angle(R_pb.T @ T[:3, :3]) < 1e-6


def test_urdfs_load_in_pybullet_without_warnings(capfd):
    from lapctl.assets import ARM_URDF, INSTRUMENT_URDF

    cid = p.connect(p.DIRECT)
    try:
        capfd.readouterr()
        p.loadURDF(str(ARM_URDF), useFixedBase=True, physicsClientId=cid)
        p.loadURDF(str(INSTRUMENT_URDF), physicsClientId=cid)
        out, err = capfd.readouterr()
    finally:
        p.disconnect(cid)
    text = (out + err).lower()
    assert "warning" not in text and "error" not in text and "no inertial" not in text, text
