"""The IBVS-QP's horizon limit and an oblique scope's clearance shapes."""

import numpy as np
import pytest

from lapctl.camera import CameraIntrinsics
from lapctl.errors import ConfigurationError
from lapctl.kinematics import (
    HORIZON_BOUND_DEG,
    STEP_LIMITS_ROLL,
    LaparoscopeArm,
    horizon_error_deg,
    horizon_reference_up,
)
from lapctl.policies.ibvs.clearance import TissueClearanceLimit
from lapctl.policies.ibvs.controller import IBVSController
from lapctl.policies.ibvs.limits import ArmState, HorizonLimit

CAM = CameraIntrinsics(128, 128)
MARKER_M = 0.012


def _features(arm, q, point):
    sx, sy = CAM.feature_to_metric_scale()
    T = arm.camera_pose(q)
    p = T[:3, :3].T @ (point - T[:3, 3])
    return np.array([p[0] / p[2] / sx, p[1] / p[2] / sy, MARKER_M * CAM.fx / (p[2] * CAM.width)])


def _turning_task(horizon_bound_deg):
    """Servo a marker at x = 0.6 to a target 40 deg around the image centre: a roll asks for it."""
    arm = LaparoscopeArm()
    ctrl = IBVSController(
        arm, step_limits=STEP_LIMITS_ROLL, intrinsics=CAM, horizon_bound_deg=horizon_bound_deg
    )
    sx, _ = CAM.feature_to_metric_scale()
    q = arm.home()
    T = arm.camera_pose(q)
    point = T[:3, :3] @ np.array([0.6 * sx * 0.06, 0.0, 0.06]) + T[:3, 3]
    size = _features(arm, q, point)[2]
    th = np.deg2rad(40.0)
    target = [0.6 * np.cos(th), 0.6 * np.sin(th), size]
    up = horizon_reference_up(arm)
    hs = []
    for _ in range(25):
        q = q + ctrl.step(q, _features(arm, q, point), target)
        hs.append(horizon_error_deg(arm.camera_pose(q), up))
    return np.array(hs)


def test_horizon_constraint_is_active_at_its_bound():
    free = _turning_task(None)
    assert np.abs(free).max() > HORIZON_BOUND_DEG + 1.5  # the task turns the image beyond 10 deg
    bounded = _turning_task(HORIZON_BOUND_DEG)
    assert np.abs(bounded).max() <= HORIZON_BOUND_DEG + 0.05
    assert abs(bounded[-1]) == pytest.approx(HORIZON_BOUND_DEG, abs=0.05)  # stopped at the bound


def test_horizon_limit_joins_the_defaults_only_with_roll_free():
    assert not any(isinstance(lim, HorizonLimit) for lim in IBVSController().limits)
    ctrl = IBVSController(step_limits=STEP_LIMITS_ROLL)
    (lim,) = [lim for lim in ctrl.limits if isinstance(lim, HorizonLimit)]
    assert lim.bound_deg == HORIZON_BOUND_DEG
    assert not any(
        isinstance(lim, HorizonLimit)
        for lim in IBVSController(step_limits=STEP_LIMITS_ROLL, horizon_bound_deg=None).limits
    )
    with pytest.raises(ConfigurationError, match="horizon bound_deg"):
        HorizonLimit(LaparoscopeArm(), bound_deg=0.0)
    with pytest.raises(ConfigurationError, match="horizon_bound_deg sets the default limits"):
        IBVSController(limits=[], horizon_bound_deg=5.0)


def test_oblique_scope_clearance_is_posed_by_the_shaft():
    arm = LaparoscopeArm(scope_angle_deg=30)
    ctrl = IBVSController(arm)
    q = arm.home()
    q[3] = 0.14  # the tip 10 mm above the tissue
    seen = []

    class Spy(TissueClearanceLimit):
        def compute_qp_inequalities(self, state):
            seen.append(state)
            return super().compute_qp_inequalities(state)

    ctrl.limits = [Spy()]
    ctrl.step(q, [0.0, 0.0, 0.15], [0.0, 0.0, 0.15])
    (state,) = seen
    np.testing.assert_allclose(state.world_T_shaft, arm.shaft_pose(q), atol=1e-12)
    lim = TissueClearanceLimit()
    # the shaft is vertical: its lowest point, the tip's rim, is 10 mm - nothing of the radius
    assert lim.distance_m(state.world_T_shaft) == pytest.approx(0.010, abs=1e-6)
    rows = lim.compute_qp_inequalities(state)
    assert rows is not None and rows.h[0] == pytest.approx(0.005, abs=1e-6)
    # inserting (joint8) is what brings the scope down: the row limits it
    assert rows.G[0, 3] == pytest.approx(1.0, abs=1e-6)


def test_zero_degree_scope_has_no_shaft_pose():
    seen = []

    class Spy(TissueClearanceLimit):
        def compute_qp_inequalities(self, state):
            seen.append(state)
            return None

    ctrl = IBVSController(limits=[Spy()])
    ctrl.step(ctrl.arm.home(), [0.1, 0.0, 0.15], [0.0, 0.0, 0.15])
    assert seen[0].world_T_shaft is None  # the camera's pose poses the shapes, as before


def test_horizon_rows_on_a_hand_made_state():
    arm = LaparoscopeArm()
    q = arm.home()
    q[2] = np.deg2rad(-8.0)
    T, J = arm.camera_pose_and_jacobian(q)
    rows = HorizonLimit(arm).compute_qp_inequalities(ArmState(q, T, J))
    # d h / d roll = -1 on a 0 degree scope at home; rows G dq <= h
    np.testing.assert_allclose(rows.G[:, 2], [-1.0, 1.0], atol=1e-9)
    np.testing.assert_allclose(np.rad2deg(rows.h), [2.0, 18.0], atol=1e-9)
