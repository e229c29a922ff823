"""The IBVS-QP: bounds, joint limits, clearance rows, solvers, errors."""

from __future__ import annotations

import re

import numpy as np
import pytest

from lapctl.errors import ConfigurationError, KinematicsError, SolverError
from lapctl.kinematics import STEP_LIMITS, CollisionModel, LaparoscopeArm
from lapctl.policies.ibvs.clearance import InstrumentClearanceLimit, TissueClearanceLimit
from lapctl.policies.ibvs.controller import IBVSController
from lapctl.policies.ibvs.limits import ArmState, JointPositionLimit, QPInequalities
from lapctl.policies.ibvs.qp_solver import QP_SOLVERS, check_solver

ARM = LaparoscopeArm()
TARGET = np.array([0.0, 0.0, 0.15])


def random_case(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = ARM.lower, ARM.upper
    q = rng.uniform(lo, hi)
    q[:2] = rng.uniform(-0.9, 0.9, 2)
    q[3] = rng.uniform(0.02, 0.12)
    # Put some joints exactly at a limit.
    for i in (0, 1, 3):
        if rng.random() < 0.3:
            q[i] = lo[i] if rng.random() < 0.5 else hi[i]
    features = np.array([*rng.uniform(-1.0, 1.0, 2), rng.uniform(0.03, 0.5)])
    return q, features


@pytest.mark.parametrize("solver", QP_SOLVERS)
def test_step_respects_step_bounds_and_joint_limits(solver: str) -> None:
    rng = np.random.default_rng(0)
    ctrl = IBVSController(ARM, solver=solver)
    tol = 1e-7 if solver in ("osqp", "proxqp") else 1e-10
    for _ in range(60):
        q, f = random_case(rng)
        dq = ctrl.step(q, f, TARGET)
        assert np.all(np.abs(dq) <= STEP_LIMITS + 1e-12)
        assert dq[2] == 0.0  # joint7 (roll) is held
        q1 = q + dq
        assert np.all(q1 >= ARM.lower - tol) and np.all(q1 <= ARM.upper + tol)


def test_at_a_joint_limit_the_step_does_not_push_outward() -> None:
    ctrl = IBVSController(ARM)
    q = np.array([ARM.upper[0], 0.0, 0.0, ARM.upper[3]])
    # A marker far to the right and too small asks for +joint5-ish motion and insertion.
    for f in ([0.9, 0.9, 0.05], [-0.9, -0.9, 0.05], [0.9, -0.9, 0.5]):
        dq = ctrl.step(q, f, TARGET)
        assert q[0] + dq[0] <= ARM.upper[0] + 1e-12
        assert q[3] + dq[3] <= ARM.upper[3] + 1e-12


def test_a_full_correction_is_taken_when_it_fits_the_bounds() -> None:
    # Small error, gain 1, no damping: the QP step is the Gauss-Newton step L J dq = -e.
    ctrl = IBVSController(ARM, gain=1.0, damping=0.0, limits=[])
    q = np.array([0.1, -0.05, 0.0, 0.06])
    f = np.array([0.03, -0.02, 0.155])
    sol = ctrl.solve(q, f, TARGET)
    np.testing.assert_allclose(
        sol.task_jacobian[:, [0, 1, 3]] @ sol.dq[[0, 1, 3]], -sol.error, atol=1e-9
    )
    assert np.all(np.abs(sol.action) < 1.0)


def test_solvers_agree() -> None:
    rng = np.random.default_rng(1)
    ctrls = {s: IBVSController(ARM, solver=s) for s in QP_SOLVERS}
    for _ in range(40):
        q, f = random_case(rng)
        ref = ctrls["daqp"].solve(q, f, TARGET).action
        for s, c in ctrls.items():
            # Active-set solvers agree to round-off; the iterative ones to their tolerance.
            atol = 1e-8 if s in ("daqp", "quadprog") else 2e-3
            np.testing.assert_allclose(c.solve(q, f, TARGET).action, ref, atol=atol, err_msg=s)


def test_bad_solver_name_and_bad_arguments() -> None:
    with pytest.raises(SolverError, match="unknown QP solver"):
        IBVSController(ARM, solver="cplex")
    with pytest.raises(SolverError):
        check_solver("")
    with pytest.raises(ConfigurationError):
        IBVSController(ARM, gain=1.5)
    with pytest.raises(ConfigurationError):
        IBVSController(ARM, damping=-1.0)
    with pytest.raises(ConfigurationError):
        IBVSController(ARM, weights=(1.0, 0.0, 1.0))
    with pytest.raises(ConfigurationError):
        IBVSController(ARM, limits=[object()])  # type: ignore[list-item]
    ctrl = IBVSController(ARM)
    with pytest.raises(KinematicsError):
        ctrl.step([0.0, 0.0, 0.0], [0.0, 0.0, 0.15], TARGET)
    with pytest.raises(ConfigurationError):
        ctrl.step(ARM.home(), [0.0, 0.0, -0.1], TARGET)
    with pytest.raises(ConfigurationError):
        ctrl.step(ARM.home(), [0.0, 0.0], TARGET)


class _Contradiction:
    """Two rows no step satisfies: u8 <= -0.5 and -u8 <= -0.5."""

    def compute_qp_bounds(self, state: ArmState) -> None:
        return None

    def compute_qp_inequalities(self, state: ArmState) -> QPInequalities:
        G = np.zeros((2, 4))
        G[0, 3], G[1, 3] = 1.0, -1.0
        return QPInequalities(G, np.array([-0.005, -0.005]))


@pytest.mark.parametrize("solver", ["daqp", "quadprog"])
def test_infeasible_qp_raises_solver_error(solver: str) -> None:
    ctrl = IBVSController(ARM, limits=[JointPositionLimit(ARM), _Contradiction()], solver=solver)
    with pytest.raises(SolverError):
        ctrl.step(ARM.home(), [0.1, 0.0, 0.15], TARGET)


# ----------------------------------------------------------------- clearance


@pytest.mark.parametrize("seed", range(4))
def test_tissue_clearance_row_matches_coal_and_finite_differences(seed: int) -> None:
    rng = np.random.default_rng(seed)
    cm = CollisionModel(ARM)
    lim = TissueClearanceLimit(margin_m=0.005, activation_m=1.0)
    q = np.array([*rng.uniform(-0.6, 0.6, 2), rng.uniform(-1, 1), rng.uniform(0.05, 0.14)])
    T, J = ARM.camera_pose_and_jacobian(q)
    d = cm.scope_to_tissue(q)
    assert lim.distance_m(T) == pytest.approx(d, abs=1e-9)
    rows = lim.compute_qp_inequalities(ArmState(q, T, J))
    assert rows is not None
    h = 1e-7
    fd = np.array(
        [
            (cm.scope_to_tissue(q + h * e) - cm.scope_to_tissue(q - h * e)) / (2 * h)
            for e in np.eye(4)
        ]
    )
    np.testing.assert_allclose(-rows.G[0], fd, atol=1e-6)
    assert rows.h[0] == pytest.approx(d - 0.005)


def test_tissue_clearance_is_inactive_far_from_the_tissue() -> None:
    T, J = ARM.camera_pose_and_jacobian(ARM.home())
    assert TissueClearanceLimit().compute_qp_inequalities(ArmState(ARM.home(), T, J)) is None


def test_instrument_clearance_row_matches_finite_differences() -> None:
    cm = CollisionModel(ARM)
    lim = InstrumentClearanceLimit(activation_m=1.0)
    q = np.array([0.2, -0.1, 0.3, 0.08])
    # An instrument shaft crossing below-right of the scope tip, tilted.
    c, s = np.cos(0.6), np.sin(0.6)
    W = np.eye(4)
    W[:3, :3] = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    W[:3, 3] = [0.04, 0.02, 0.03]
    T, J = ARM.camera_pose_and_jacobian(q)
    d = cm.scope_to_instrument(q, W)
    assert d > 0.005
    assert lim.distance_m(T, W) == pytest.approx(d, abs=1e-6)
    rows = lim.compute_qp_inequalities(ArmState(q, T, J, W))
    assert rows is not None
    h = 1e-5
    fd = np.array(
        [
            (cm.scope_to_instrument(q + h * e, W) - cm.scope_to_instrument(q - h * e, W)) / (2 * h)
            for e in np.eye(4)
        ]
    )
    np.testing.assert_allclose(-rows.G[0], fd, atol=1e-5)
    assert lim.compute_qp_inequalities(ArmState(q, T, J, None)) is None


def test_tissue_clearance_stops_the_insertion() -> None:
    # The marker lies on the tissue and looks small: the law wants to insert, the
    # clearance row keeps the scope tip above the margin.
    ctrl = IBVSController(ARM)
    margin = 0.005
    q = np.array([0.0, 0.0, 0.0, 0.12])
    for _ in range(20):
        q = q + ctrl.step(q, [0.0, 0.0, 0.05], TARGET)
        assert CollisionModel(ARM).scope_to_tissue(q) >= margin - 1e-6
    assert CollisionModel(ARM).scope_to_tissue(q) == pytest.approx(margin, abs=1e-4)


@pytest.mark.parametrize(
    "task,needle",
    [
        ((np.zeros((2, 5)), np.zeros(2)), "matrix (m, 6) and error (m,)"),
        ((np.zeros((2, 6)), np.zeros(3)), "matrix (m, 6) and error (m,)"),
        ((np.zeros((2, 6)), np.zeros(2), np.zeros(3)), "keep_lower and keep_upper, or neither"),
        ((np.zeros((2, 6)), np.zeros(2), np.zeros(2), np.zeros(2)), "are (3,) each"),
        ((np.full((1, 6), np.nan), np.zeros(1)), "must be finite"),
    ],
)
def test_a_bad_secondary_task_is_refused_clearly(task, needle) -> None:
    from lapctl.errors import ConfigurationError
    from lapctl.policies.ibvs.controller import IBVSController, SecondaryTask

    ctrl = IBVSController()
    q = ctrl.arm.home()
    with pytest.raises(ConfigurationError, match=re.escape(needle)):
        ctrl.solve(
            q, np.array([0.3, 0.2, 0.1]), np.array([0.0, 0.0, 0.15]), secondary=SecondaryTask(*task)
        )
