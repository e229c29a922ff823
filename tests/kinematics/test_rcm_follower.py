"""The software RCM: random scope motions on the serial arms keep the shaft through the trocar."""

import numpy as np
import pinocchio as pin
import pytest

from lapctl.errors import JointLimitError, KinematicsError, SolverError
from lapctl.kinematics import (
    ArmCollisionModel,
    LaparoscopeArm,
    RcmFollower,
    SelfClearance,
    TissueClearance,
    make_arm,
)
from lapctl.kinematics.rcm_follower import StepState

#: One random step of each scope coordinate: the paper's 2 deg and 10 mm, roll 5 deg.
STEP = np.array([np.deg2rad(2.0), np.deg2rad(2.0), np.deg2rad(5.0), 0.010])


def _random_walk(follower, rng, n_steps):
    arm = follower.arm
    lo, hi = arm.scope_reference.lower, arm.scope_reference.upper
    q, s = arm.home(), arm.scope_home()
    cm = ArmCollisionModel(arm)
    rcm, converged = [], 0
    for _ in range(n_steps):
        delta = np.zeros(4)
        k = rng.integers(4)
        delta[k] = rng.choice([-1.0, 1.0]) * STEP[k]
        s = np.clip(s + delta, lo, hi)
        out = follower.step(q, s)
        q = out.q
        assert arm.within_limits(q, tol=0.0), q
        c = cm.clearances(q)
        assert c.tissue_m > 0.005 - 1e-4, c  # TissueClearance's margin
        assert c.self_m > 0.0, c
        rcm.append(out.rcm_error_m)
        assert abs(out.rcm_error_m - arm.rcm_error(q)) < 1e-15
        converged += out.converged
    return np.array(rcm), converged


@pytest.mark.parametrize(
    "name, angle, seed",
    [("lbr-iiwa", 0, 0), ("lbr-iiwa", 30, 1), ("panda", 0, 2), ("panda", 45, 3)],
)
def test_random_scope_motions_keep_the_rcm(name, angle, seed):
    follower = RcmFollower(make_arm(name, scope_angle_deg=angle))
    rcm, converged = _random_walk(follower, np.random.default_rng(seed), 60)
    assert rcm.max() <= 0.5e-3 and rcm.mean() <= 0.1e-3, (rcm.max(), rcm.mean())
    assert (
        converged >= 30
    )  # most targets are reached; the rest are stopped by a limit or the tissue


@pytest.mark.parametrize("name", ["lbr-iiwa", "panda"])
def test_a_scope_step_lands_on_the_lapctl_arms_camera_pose(name):
    arm = make_arm(name, scope_angle_deg=30)
    ref = LaparoscopeArm(scope_angle_deg=30)
    follower = RcmFollower(arm)
    q = arm.home()
    for s in ([0.035, 0.0, 0.0, 0.05], [0.035, -0.035, 0.09, 0.06], [0.0, -0.035, 0.09, 0.07]):
        out = follower.step(q, s)
        assert out.converged and out.iterations < follower.max_iterations
        np.testing.assert_allclose(arm.camera_pose(out.q), ref.camera_pose(s), atol=3e-5)
        assert out.rcm_error_m < 1e-5
        q = out.q


def test_the_tissue_stops_the_scope_short():
    arm = make_arm("lbr-iiwa")
    follower = RcmFollower(arm)
    q, s = arm.home(), arm.scope_home()
    for insertion in np.arange(0.06, 0.21, 0.01):  # the tip would reach z = -0.05
        s[3] = insertion
        out = follower.step(q, s)
        q = out.q
    assert not out.converged
    tip_z = arm.camera_pose(q)[2, 3]
    assert 0.010 - 1e-4 <= tip_z < 0.012  # 5 mm margin + the 5 mm scope radius
    assert out.rcm_error_m < 1e-4
    without = RcmFollower(arm, constraints=())
    assert arm.camera_pose(without.step(arm.home(), s).q)[2, 3] < 0.0


def test_clearance_rows_are_the_derivatives_of_the_distances():
    arm = make_arm("panda")
    cm = ArmCollisionModel(arm)
    rng = np.random.default_rng(8)
    q = arm.home() + rng.uniform(-0.2, 0.2, 7)
    data = arm.model.createData()
    pin.computeJointJacobians(arm.model, data, q)
    fid = arm.model.getFrameId("scope_link")
    T = pin.updateFramePlacement(arm.model, data, fid)
    J = pin.getFrameJacobian(arm.model, data, fid, pin.LOCAL)
    state = StepState(arm, cm, data, q, T, J)
    far = SelfClearance(activation_m=10.0, gain=1.0, margin_m=1e-9)
    G, h = far.rows(state)
    assert len(G) == len(cm.pairs)
    d0 = np.array([cm.pair_distance(data, i, j).distance_m for i, j in cm.pairs])
    np.testing.assert_allclose(h, d0 - 1e-9, atol=1e-12)
    dq = rng.normal(size=7) * 1e-6
    data2 = arm.model.createData()
    pin.forwardKinematics(arm.model, data2, q + dq)
    moved = np.array([cm.pair_distance(data2, i, j).distance_m for i, j in cm.pairs])
    np.testing.assert_allclose(moved - d0, -G @ dq, atol=1e-11)
    Gt, ht = TissueClearance(activation_m=10.0, gain=1.0, margin_m=1e-9).rows(state)
    np.testing.assert_allclose(np.sort(ht), np.sort(cm.tissue_distances(q)) - 1e-9, atol=1e-10)


def test_bad_follower_input():
    arm = make_arm("panda")
    with pytest.raises(KinematicsError, match="arm must be a SerialArm"):
        RcmFollower(LaparoscopeArm())
    with pytest.raises(KinematicsError, match="dt_s must be"):
        RcmFollower(arm, dt_s=0)
    with pytest.raises(KinematicsError, match="max_iterations"):
        RcmFollower(arm, max_iterations=0)
    with pytest.raises(SolverError, match="not installed"):
        RcmFollower(arm, solver="gurobi")
    follower = RcmFollower(arm)
    with pytest.raises(KinematicsError, match="world_T_target"):
        follower.qp_step(arm.home(), np.eye(3))
    with pytest.raises(KinematicsError, match="finite"):
        follower.step([np.nan] * 7, arm.scope_home())
    with pytest.raises(JointLimitError, match="scope coordinates"):
        follower.step(arm.home(), [2.0, 0.0, 0.0, 0.05])
    with pytest.raises(KinematicsError, match=r"shape \(4,\)"):
        follower.step(arm.home(), [0.0, 0.0, 0.05])


def test_solvers_agree_on_a_step():
    arm = make_arm("lbr-iiwa")
    T = arm.scope_pose([0.03, -0.02, 0.05, 0.07])
    steps = [RcmFollower(arm, solver=s).qp_step(arm.home(), T) for s in ("daqp", "quadprog")]
    np.testing.assert_allclose(steps[0], steps[1], atol=1e-8)


@pytest.mark.parametrize("name", ["lbr-iiwa", "panda"])
def test_the_conservative_bounds_never_miss_a_near_pair(name):
    arm = make_arm(name)
    cm = ArmCollisionModel(arm)
    rng = np.random.default_rng(4)
    data = arm.model.createData()
    q = arm.home()
    for _ in range(40):
        q = np.clip(q + rng.uniform(-0.15, 0.15, 7), arm.lower, arm.upper)
        pin.forwardKinematics(arm.model, data, q)
        for within in (0.05, 0.2):
            near = {(pd.i, pd.j) for pd in cm.near_pairs(data, q, within)}
            exact = {
                (int(i), int(j))
                for i, j in cm.pairs
                if cm.pair_distance(data, int(i), int(j)).distance_m < within
            }
            assert near == exact
            tissue = {tp.capsule for tp in cm.near_tissue(data, q, within)}
            d = cm.tissue_distances(q)[:-1]  # the links; leaves the model's own data at q
            assert tissue == {
                int(k) for k, dk in zip(cm.moving[:-1], d, strict=True) if dk < within
            }
