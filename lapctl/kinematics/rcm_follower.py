r"""The software RCM: a QP that moves a serial arm so that its scope follows a motion about the trocar.

Each QP step finds the joint step :math:`\delta q` that brings the scope's tip
frame (rigidly the camera) towards a target pose, while the shaft keeps
passing through the trocar:

.. math::

   \min_{\delta q}\ \tfrac12 \lVert J\,\delta q - e \rVert_W^2
       + \tfrac{\mu}{2} \lVert \delta q \rVert^2
       + \tfrac{\nu}{2} \lVert \delta q - (q_\text{home} - q) \rVert^2
   \quad\text{s.t.}\quad
   J_\text{rcm}\,\delta q = e_\text{rcm},\quad
   \underline{\delta q} \le \delta q \le \overline{\delta q},\quad
   G\,\delta q \le h

* :math:`J` is the (6, n) Jacobian of ``scope_link`` in its own frame (rows
  :math:`[v; \omega]`), :math:`e = \log(T^{-1} T_\text{target})` the pose
  error as a twist, clamped to a trust region (``max_step_m``,
  ``max_step_rad``) so that each linearised step stays small;
* the RCM rows (an equality) are the RCM Jacobian of Aghakhani et al.
  (N. Aghakhani, M. Geravand, N. Shahriari, M. Vendittelli, G. Oriolo, *Task
  control with remote center of motion constraint for minimally invasive
  robotic surgery*, ICRA 2013), the formulation implemented in RViMLab/rcm
  (M. Huber et al., ISMR 2021): the velocity of the shaft point nearest the
  trocar, :math:`p_c = p_\text{tip} + t\,z` with
  :math:`t = z^\top(p_\text{trocar} - p_\text{tip})`, in the two directions
  across the shaft (the motion along the shaft, Aghakhani's
  :math:`\dot\lambda` column, is free), must cancel the offset
  :math:`e_\text{rcm}` of the trocar from the shaft; in the shaft frame,
  :math:`J_\text{rcm} = [J_{v_x} + t J_{\omega_y};\ J_{v_y} - t J_{\omega_x}]`;
* the bounds are the joint position limits (less ``limit_margin_rad``) and the
  velocity limits times ``dt_s``;
* :math:`G\,\delta q \le h` are the constraint objects of ``constraints``
  (pink's design: a list), here linearised coal distances with a velocity
  damper (Faverjon and Tournassoud, ICRA 1987):
  :math:`\dot d \ge -\xi\,(d - d_\text{safe})` for the tissue
  (:class:`TissueClearance`: the plane, or a height field such as scenario
  D's cavity, :meth:`RcmFollower.set_tissue`, with the normal of its tangent
  plane) and for non-adjacent link pairs
  (:class:`SelfClearance`); a row is added only while its distance is
  within ``activation_m``.

When the hard RCM row makes the QP infeasible (limits or a clearance pinned
against it), the step is solved again with the RCM as a heavily weighted
cost, and the follower counts it (:attr:`FollowStep.soft_steps`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple, Protocol

import numpy as np
import pinocchio as pin
import qpsolvers
from numpy.typing import ArrayLike

from lapctl._validation import check_int, is_number
from lapctl.errors import KinematicsError, SolverError
from lapctl.kinematics.arm_collision import ArmCollisionModel
from lapctl.kinematics.collision import TISSUE_MARGIN_M, _check_pose
from lapctl.kinematics.serial_arm import SerialArm
from lapctl.kinematics.tissue_surface import TissueSurface

__all__ = [
    "RcmFollower",
    "FollowStep",
    "StepState",
    "ClearanceConstraint",
    "TissueClearance",
    "SelfClearance",
    "scope_coordinate_limits",
]

_SOFT_RCM_WEIGHT = 1e6
_NO_BOUND = 1e30  # DAQP's infinity


def _solve_daqp(
    P: np.ndarray,
    c: np.ndarray,
    G: np.ndarray | None,
    h: np.ndarray | None,
    A: np.ndarray | None,
    b: np.ndarray | None,
    lb: np.ndarray,
    ub: np.ndarray,
) -> np.ndarray:
    """The QP of :meth:`RcmFollower._solve` through ``daqp.solve`` (bounds, equalities, rows)."""
    import daqp

    rows, upper, lower, sense = [], [ub], [lb], [np.zeros(len(lb), dtype=np.intc)]
    if A is not None and b is not None:
        rows.append(A)
        upper.append(b)
        lower.append(b)
        sense.append(np.full(len(b), 5, dtype=np.intc))  # 5: an equality
    if G is not None and h is not None:
        rows.append(G)
        upper.append(h)
        lower.append(np.full(len(h), -_NO_BOUND))
        sense.append(np.zeros(len(h), dtype=np.intc))
    M = np.vstack(rows) if rows else np.zeros((0, len(c)))
    x, _, exitflag, _ = daqp.solve(
        P, c, M, np.concatenate(upper), np.concatenate(lower), np.concatenate(sense)
    )
    if exitflag < 1 or not np.isfinite(x).all():
        raise SolverError(f"QP solver 'daqp' found no solution (exit flag {exitflag})")
    return np.asarray(x, dtype=float)


def scope_coordinate_limits(arm: SerialArm) -> tuple[np.ndarray, np.ndarray]:
    """The limits of the scope coordinates (those of the lapctl arm's joints 5–8)."""
    return arm.scope_reference.lower, arm.scope_reference.upper


class StepState:
    """What one QP step knows of the arm at ``q`` (forward kinematics and Jacobians done).

    Constraint objects read it; :meth:`point_rows` gives the rows of the
    velocity of world points on capsules along given normals.
    """

    __slots__ = ("arm", "collision", "data", "q", "world_T_shaft", "shaft_jacobian", "_ends")

    def __init__(
        self,
        arm: SerialArm,
        collision: ArmCollisionModel,
        data: pin.Data,
        q: np.ndarray,
        world_T_shaft: pin.SE3,
        shaft_jacobian: np.ndarray,
    ) -> None:
        self.arm, self.collision, self.data, self.q = arm, collision, data, q
        self.world_T_shaft = world_T_shaft
        #: (6, n) Jacobian of ``scope_link`` in its own frame, rows [v; w].
        self.shaft_jacobian = shaft_jacobian
        self._ends: tuple[np.ndarray, np.ndarray] | None = None

    def endpoints(self) -> tuple[np.ndarray, np.ndarray]:
        """World endpoints of the capsules (computed once per step)."""
        if self._ends is None:
            self._ends = self.collision.endpoints(self.data, self.world_T_shaft)
        return self._ends

    def point_row(self, capsule: int, point: np.ndarray, normal: np.ndarray) -> np.ndarray:
        """``normal · d(point)/dq`` for a world ``point`` moving with capsule ``capsule``."""
        jid = int(self.collision.joint_ids[capsule])
        if jid == 0:
            return np.zeros(self.arm.n_active)
        J = pin.getJointJacobian(self.arm.model, self.data, jid, pin.LOCAL_WORLD_ALIGNED)
        r = point - self.data.oMi[jid].translation
        return normal @ J[:3] - np.cross(normal, r) @ J[3:]


class ClearanceConstraint(Protocol):
    """A linearised inequality of the QP: rows ``G δq ≤ h`` at a step (possibly none)."""

    def rows(self, state: StepState) -> tuple[np.ndarray, np.ndarray] | None:
        """``(G, h)`` at ``state``, or ``None`` when nothing is near."""
        ...


def _check_positive(value: Any, name: str) -> float:
    if not (is_number(value) and np.isfinite(value) and value > 0):
        raise KinematicsError(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)


class TissueClearance:
    r"""Every capsule (arm and scope) stays ``margin_m`` above the tissue.

    A plane: one row for the scope's tip and one for each link's lowest end.
    A height field (:meth:`ArmCollisionModel.set_tissue`): one row for each
    local minimum of the distance along the scope's and the links' axes
    (:meth:`ArmCollisionModel.near_surface`), along the surface's normal there
    (:func:`~lapctl.kinematics.tissue_surface.surface_distances`: the tangent
    plane, an approximation where the surface's radius of curvature is large
    against the distance).

    Args:
        margin_m: The smallest allowed distance (5 mm, as the simulator's refusal).
        activation_m: Rows are added for capsules within this distance.
        gain: The velocity damper's :math:`\xi` (0–1].
        links: Check the arm's links too, not only the scope.
    """

    def __init__(
        self,
        margin_m: float = TISSUE_MARGIN_M,
        activation_m: float = 0.03,
        gain: float = 0.5,
        links: bool = True,
    ) -> None:
        self.links = bool(links)
        self.margin_m = _check_positive(margin_m, "margin_m")
        self.activation_m = _check_positive(activation_m, "activation_m")
        self.gain = _check_positive(gain, "gain")

    def rows(self, state: StepState) -> tuple[np.ndarray, np.ndarray] | None:
        """Rows for the scope tip and the links near the tissue (``None`` when none is)."""
        cm = state.collision
        T = state.world_T_shaft
        G, h = [], []
        if not cm.tissue_is_plane:
            for tp in cm.near_surface(state.data, state.q, T, self.activation_m, self.links):
                G.append(-state.point_row(tp.capsule, tp.point, tp.normal))
                h.append(self.gain * (tp.distance_m - self.margin_m))
            return (np.array(G), np.array(h)) if G else None
        # The scope's lowest point is its tip (the shaft frame's origin), pointing down.
        tip_gap = T.translation[2] - cm.radii[-1] - cm.tissue_height_m
        if tip_gap < self.activation_m:
            G.append(-(T.rotation[2] @ state.shaft_jacobian[:3]))
            h.append(self.gain * (tip_gap - self.margin_m))
        if self.links:
            for tp in cm.near_tissue(state.data, state.q, self.activation_m):
                G.append(-state.point_row(tp.capsule, tp.point, tp.normal))
                h.append(self.gain * (tp.distance_m - self.margin_m))
        if not G:
            return None
        return np.array(G), np.array(h)


class SelfClearance:
    """Non-adjacent capsules (:attr:`ArmCollisionModel.pairs`) stay ``margin_m`` apart.

    coal measures (distance and witness points) only the pairs that may be within
    ``activation_m``: :meth:`ArmCollisionModel.near_pairs` bounds how far each
    pair can have come since it was last measured (conservative advancement).
    """

    def __init__(
        self, margin_m: float = 0.01, activation_m: float = 0.05, gain: float = 0.5
    ) -> None:
        self.margin_m = _check_positive(margin_m, "margin_m")
        self.activation_m = _check_positive(activation_m, "activation_m")
        self.gain = _check_positive(gain, "gain")

    def rows(self, state: StepState) -> tuple[np.ndarray, np.ndarray] | None:
        """Rows for the pairs within ``activation_m`` (``None`` when none is)."""
        G, h = [], []
        for pd in state.collision.near_pairs(state.data, state.q, self.activation_m):
            gap = pd.point_j - pd.point_i
            n = gap / max(float(np.linalg.norm(gap)), 1e-12)
            row = state.point_row(pd.j, pd.point_j, n) - state.point_row(pd.i, pd.point_i, n)
            G.append(-row)
            h.append(self.gain * (pd.distance_m - self.margin_m))
        if not G:
            return None
        return np.array(G), np.array(h)


class FollowStep(NamedTuple):
    """The result of :meth:`RcmFollower.step`.

    ``iterations`` counts the QP steps applied; the errors are those of the
    returned ``q`` (the pose error twist's linear and angular norms against the
    target, and :meth:`SerialArm.rcm_error`); ``soft_steps`` counts the steps
    solved with the RCM as a cost (the hard row was infeasible).
    """

    q: np.ndarray
    converged: bool
    iterations: int
    position_error_m: float
    rotation_error_rad: float
    rcm_error_m: float
    soft_steps: int


class RcmFollower:
    """Moves a :class:`SerialArm` so that its scope follows scope coordinates, the RCM held by a QP.

    Args:
        arm: The arm.
        constraints: The clearance constraints (default: :class:`TissueClearance`
            and :class:`SelfClearance`); ``()`` for none.
        tissue_height_m: The tissue plane of the collision model.
        tissue: Another tissue surface (:meth:`set_tissue`): e.g. scenario D's
            ``CavityShape``; ``None``: the plane ``z = tissue_height_m``.
        dt_s: The duration of one QP step (joint velocity limits × ``dt_s`` bound it).
        max_step_m: The trust region of one step's tip translation.
        max_step_rad: The trust region of one step's rotation.
        max_iterations: QP steps at most per :meth:`step`.
        tolerance_m: :meth:`step` stops when the tip is this close to its target ...
        tolerance_rad: ... and turned this little from it.
        rotation_weight_m2: Weight of the rotation error against the position error (m²/rad²).
        limit_margin_rad: The QP keeps this far inside the joint position limits.
        solver: The qpsolvers back-end (DAQP, the IBVS-QP's measured default).
        daqp_api: For ``solver="daqp"``, call DAQP's own ``daqp.solve`` (the same
            solver without qpsolvers' per-call conversions, which cost several
            times the solve: ``benchmarks/perf_qp.py``); ``False`` goes through qpsolvers.

    Example:
        >>> import numpy as np
        >>> from lapctl.kinematics import make_arm
        >>> arm = make_arm("lbr-iiwa")
        >>> follower = RcmFollower(arm)
        >>> s = arm.scope_home() + np.array([np.deg2rad(2.0), 0.0, 0.0, 0.01])
        >>> out = follower.step(arm.home(), s)
        >>> out.converged, out.rcm_error_m < 1e-4
        (True, True)
    """

    def __init__(
        self,
        arm: SerialArm,
        *,
        constraints: Sequence[ClearanceConstraint] | None = None,
        tissue_height_m: float = 0.0,
        tissue: object = None,
        dt_s: float = 0.01,
        max_step_m: float = 0.004,
        max_step_rad: float = 0.008,
        max_iterations: int = 30,
        tolerance_m: float = 1e-5,
        tolerance_rad: float = 2e-5,
        rotation_weight_m2: float = 0.01,
        limit_margin_rad: float = 0.02,
        solver: str = "daqp",
        daqp_api: bool = True,
    ) -> None:
        if not isinstance(arm, SerialArm):
            raise KinematicsError(
                f"arm must be a SerialArm (the lapctl arm holds its RCM mechanically), got {arm!r}"
            )
        self.arm = arm
        self.collision = ArmCollisionModel(arm, tissue_height_m=tissue_height_m, tissue=tissue)
        if constraints is not None and (
            isinstance(constraints, (str, bytes))
            or not isinstance(constraints, Sequence)
            or not all(callable(getattr(c, "rows", None)) for c in constraints)
        ):
            raise KinematicsError(
                "constraints must be a sequence of clearance constraints (objects with "
                f"rows(state), e.g. TissueClearance(), SelfClearance()), got {constraints!r:.80}"
            )
        self.constraints: list[ClearanceConstraint] = (
            [TissueClearance(), SelfClearance()] if constraints is None else list(constraints)
        )
        self.dt_s = _check_positive(dt_s, "dt_s")
        self.max_step_m = _check_positive(max_step_m, "max_step_m")
        self.max_step_rad = _check_positive(max_step_rad, "max_step_rad")
        self.max_iterations = check_int(max_iterations, "max_iterations", 1, error=KinematicsError)
        self.tolerance_m = _check_positive(tolerance_m, "tolerance_m")
        self.tolerance_rad = _check_positive(tolerance_rad, "tolerance_rad")
        w = _check_positive(rotation_weight_m2, "rotation_weight_m2")
        self.limit_margin_rad = _check_positive(limit_margin_rad, "limit_margin_rad")
        if solver not in qpsolvers.available_solvers:
            raise SolverError(
                f"QP solver {solver!r} is not installed; installed: "
                f"{', '.join(qpsolvers.available_solvers)}"
            )
        self.solver = solver
        self._daqp_api = bool(daqp_api) and solver == "daqp"
        self._w = np.array([1.0, 1.0, 1.0, w, w, w])
        self._data = arm.model.createData()
        self._fid = arm._shaft_fid
        self._lo = arm.lower + self.limit_margin_rad
        self._hi = arm.upper - self.limit_margin_rad
        self._vstep = arm.velocity_limits * self.dt_s
        self._home = arm.home()
        self._rcm = arm.rcm_point
        self._damping = 1e-8
        self._posture = 1e-9

    @property
    def tissue(self) -> TissueSurface:
        """The tissue surface the clearance rows keep the arm above."""
        return self.collision.tissue

    def set_tissue(self, surface: object) -> None:
        """Keep the arm above another tissue surface from the next step on.

        Args:
            surface: ``None`` or a number (the plane ``z``), a pair of callables
                ``(height, slope)`` of world ``(x, y)``, or an object with
                ``height_m(x, y)`` and ``gradient(x, y)`` and optionally
                ``half_extent_m`` (scenario D's ``CavityShape``: the env sets its own, once).

        Raises:
            KinematicsError: For anything else.
        """
        self.collision.set_tissue(surface)

    def _errors(self, q: np.ndarray, target: pin.SE3) -> tuple[pin.SE3, np.ndarray]:
        pin.computeJointJacobians(self.arm.model, self._data, q)  # includes forward kinematics
        T = pin.updateFramePlacement(self.arm.model, self._data, self._fid)
        return T, pin.log6(T.actInv(target)).vector

    def qp_step(self, q: ArrayLike, world_T_target: ArrayLike | pin.SE3) -> np.ndarray:
        """One QP step: the joint step ``δq`` towards the scope tip pose ``world_T_target``.

        ``q`` must lie within the limits; the target is a 4×4 ``world_T_shaft``
        (or a ``pin.SE3``), e.g. :meth:`SerialArm.scope_pose`.

        Raises:
            KinematicsError: For a bad ``q`` or target.
            SolverError: When even the soft-RCM QP has no solution.
        """
        arr = self.arm.check_within_limits(q)
        return self._qp(arr, self._target(world_T_target))[0]

    def _target(self, world_T_target: ArrayLike | pin.SE3) -> pin.SE3:
        if isinstance(world_T_target, pin.SE3):
            return world_T_target
        return pin.SE3(_check_pose(world_T_target, "world_T_target"))

    def _qp(self, q: np.ndarray, target: pin.SE3) -> tuple[np.ndarray, np.ndarray, bool]:
        T, e = self._errors(q, target)
        model, data = self.arm.model, self._data
        J = pin.getFrameJacobian(model, data, self._fid, pin.LOCAL)
        # Trust region on the tracking error (the RCM row is not scaled).
        lin = float(np.linalg.norm(e[:3]))
        ang = float(np.linalg.norm(e[3:]))
        scale = min(1.0, self.max_step_m / max(lin, 1e-15), self.max_step_rad / max(ang, 1e-15))
        e_step = e * scale
        # RCM (Aghakhani et al. 2013): the shaft point nearest the trocar, in the shaft frame.
        R, p = T.rotation, T.translation
        d = R.T @ (self._rcm - p)
        t = d[2]
        A = np.vstack([J[0] + t * J[4], J[1] - t * J[3]])
        b = d[:2]
        JW = J.T * self._w
        n = model.nv
        P = JW @ J + (self._damping + self._posture) * np.eye(n)
        c = -(JW @ e_step) - self._posture * (self._home - q)
        lb = np.minimum(np.maximum(self._lo - q, -self._vstep), 0.0)
        ub = np.maximum(np.minimum(self._hi - q, self._vstep), 0.0)
        G, h = self._clearance_rows(q, T, J)
        try:
            dq = self._solve(P, c, G, h, A, b, lb, ub)
            return dq, e, False
        except SolverError:
            Pw = P + _SOFT_RCM_WEIGHT * A.T @ A
            cw = c - _SOFT_RCM_WEIGHT * A.T @ b
            return self._solve(Pw, cw, G, h, None, None, lb, ub), e, True

    def _clearance_rows(
        self, q: np.ndarray, T: pin.SE3, J: np.ndarray
    ) -> tuple[np.ndarray | None, np.ndarray | None]:
        if not self.constraints:
            return None, None
        state = StepState(self.arm, self.collision, self._data, q, T, J)
        Gs, hs = [], []
        for constraint in self.constraints:
            rows = constraint.rows(state)
            if rows is not None:
                Gs.append(rows[0])
                hs.append(rows[1])
        if not Gs:
            return None, None
        return np.vstack(Gs), np.concatenate(hs)

    def _solve(
        self,
        P: np.ndarray,
        c: np.ndarray,
        G: np.ndarray | None,
        h: np.ndarray | None,
        A: np.ndarray | None,
        b: np.ndarray | None,
        lb: np.ndarray,
        ub: np.ndarray,
    ) -> np.ndarray:
        if self._daqp_api:  # DAQP's own call: qpsolvers' conversions cost several times the solve
            return _solve_daqp(P, c, G, h, A, b, lb, ub)
        try:
            x = qpsolvers.solve_qp(P, c, G, h, A, b, lb=lb, ub=ub, solver=self.solver)
        except (qpsolvers.QPError, ValueError, ArithmeticError) as exc:
            raise SolverError(f"QP solver {self.solver!r} failed: {exc}") from exc
        if x is None or not np.isfinite(x).all():
            raise SolverError(f"QP solver {self.solver!r} found no solution (infeasible QP)")
        return np.asarray(x, dtype=float)

    def step(self, q: ArrayLike, scope_coordinates: ArrayLike) -> FollowStep:
        """QP steps from ``q`` until the scope is at ``scope_coordinates`` (or ``max_iterations``).

        Args:
            q: The arm's joints now (within the limits).
            scope_coordinates: The target (pan, tilt, roll, insertion), within the
                lapctl arm's limits of joints 5–8.

        Returns:
            The new joints and how well they reach the target; ``converged`` is
            false when a limit or a clearance stopped the scope short.
        """
        arr = self.arm.check_within_limits(q)
        target = pin.SE3(self.arm.scope_pose(scope_coordinates))
        soft = 0
        converged = False
        e = np.zeros(6)
        k = 0
        for k in range(self.max_iterations + 1):
            if k == self.max_iterations:
                e = self._errors(arr, target)[1]
                break
            dq, e, was_soft = self._qp(arr, target)
            if (
                np.linalg.norm(e[:3]) <= self.tolerance_m
                and np.linalg.norm(e[3:]) <= self.tolerance_rad
            ):
                converged = True
                break
            soft += was_soft
            arr = np.clip(arr + dq, self.arm.lower, self.arm.upper)
        return FollowStep(
            arr,
            converged,
            k,
            float(np.linalg.norm(e[:3])),
            float(np.linalg.norm(e[3:])),
            self.arm.rcm_error(arr),
            soft,
        )
