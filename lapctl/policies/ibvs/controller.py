r"""The IBVS control law, solved as a small QP at every step.

With the features :math:`s = (x, y, \log \mathrm{size})`, their target
:math:`s^*`, the interaction matrix :math:`L(s, \hat Z)` of
:class:`~lapctl.policies.ibvs.interaction.FeatureInteraction` and the camera Jacobian
:math:`J(q)` (camera frame), the step :math:`\Delta q` of the free joints solves

.. math::

    \min_{\Delta q}\; \lVert L J\,\Delta q + k\,(s - s^*) \rVert_W^2
        + \lambda \lVert S^{-1} \Delta q \rVert^2
    \quad \text{s.t.}\quad
    -S\mathbf{1} \le \Delta q \le S\mathbf{1},\;
    \text{and every limit's rows (joint limits, clearances)},

where :math:`S` is the diagonal of per-step limits (±2°, ±2°, ±10 mm; joint7,
whose limit is 0, is held and left out of the QP; with
:data:`~lapctl.kinematics.STEP_LIMITS_ROLL` roll is free, ±5°), :math:`k \in (0, 1]` the gain
(``k = 1`` asks for the whole linearised correction in one step) and
:math:`\lambda` the damping. The QP is solved in the step-normalised variable
:math:`u = S^{-1}\Delta q \in [-1, 1]^3`, which is exactly the continuous action of
the environment (with roll free, the same components in joint order: the env's
fourth component, roll, is the third here, :data:`~lapctl.kinematics.CONTINUOUS_JOINTS_ROLL`).

With roll free the default limits also keep the horizon level
(:class:`~lapctl.policies.ibvs.limits.HorizonLimit`,
:math:`|h + J_h \Delta q| \le 10°`): rolling the scope is how the image
turns, and without roll the horizon follows pan and tilt.
The arm may have an oblique scope (``LaparoscopeArm(scope_angle_deg=30)``):
its camera Jacobian is the oblique one, and the clearance shapes are posed by
the shaft (:attr:`~lapctl.policies.ibvs.limits.ArmState.world_T_shaft`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from lapctl._validation import as_finite_vector
from lapctl.camera import CameraIntrinsics
from lapctl.errors import ConfigurationError, KinematicsError
from lapctl.kinematics.actions import STEP_LIMITS
from lapctl.kinematics.arm import LaparoscopeArm
from lapctl.policies.ibvs.clearance import TissueClearanceLimit, nonnegative, unit_gain
from lapctl.policies.ibvs.interaction import MARKER_DIAMETER_M, FeatureInteraction
from lapctl.policies.ibvs.limits import ArmState, HorizonLimit, JointPositionLimit, Limit
from lapctl.policies.ibvs.qp_solver import DEFAULT_QP_SOLVER, check_solver, solve_qp
from lapctl.task import HORIZON_BOUND_DEG

__all__ = ["IBVSController", "IBVSSolution", "SecondaryTask"]

#: Fraction of a row's range left feasible when a box-unreachable inequality is relaxed.
_RELAX = 1e-3


def _three(value: Any, name: str) -> tuple[float, float, float]:
    """Three finite floats from a length-3 vector (cheap check for the hot path)."""
    try:
        a, b, c = value
        x, y, z = float(a), float(b), float(c)
    except (TypeError, ValueError) as exc:
        raise ConfigurationError(f"{name} must be 3 numbers (x, y, size), got {value!r}") from exc
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        raise ConfigurationError(f"{name} must be finite, got {[x, y, z]}")
    return x, y, z


class IBVSSolution(NamedTuple):
    """One solved control step.

    Fields:
        dq: Joint step (4,) (rad, rad, rad, m); held joints are 0.
        action: The step of the free joints divided by their step limits, in [-1, 1].
        error: Feature error ``s - s*`` (3,) in ``(x, y, log size)``.
        task_jacobian: ``L J`` (3, 4): ``d s / d q`` at this state.
    """

    dq: np.ndarray
    action: np.ndarray
    error: np.ndarray
    task_jacobian: np.ndarray


class SecondaryTask(NamedTuple):
    r"""A soft secondary task of :meth:`IBVSController.solve`, and where it may take the primary.

    Fields:
        matrix: Interaction rows :math:`L_2` (m, 6) in the camera frame, weights included.
        error: Their errors :math:`e_2` (m,), weights included; the objective
            gains :math:`\lVert L_2 J\,\Delta q + k\,e_2 \rVert^2`.
        keep_lower: With ``keep_upper``, bounds (3,) on the primary's
            linearised next error :math:`e + L J\,\Delta q` in ``(x, y, log
            size)``: hard rows of the QP, so the secondary task acts only
            inside them (``None``: no bounds).
        keep_upper: See ``keep_lower``.
    """

    matrix: np.ndarray
    error: np.ndarray
    keep_lower: np.ndarray | None = None
    keep_upper: np.ndarray | None = None

    def checked(self) -> SecondaryTask:
        """This task as float arrays of the documented shapes, all finite.

        Raises:
            ConfigurationError: Another shape, a non-finite number, or one bound without the other.
        """
        L, e = np.asarray(self.matrix, dtype=float), np.asarray(self.error, dtype=float)
        if L.ndim != 2 or L.shape[1] != 6 or e.shape != (L.shape[0],):
            raise ConfigurationError(
                f"a SecondaryTask needs matrix (m, 6) and error (m,), got {L.shape} and {e.shape}"
            )
        if (self.keep_lower is None) != (self.keep_upper is None):
            raise ConfigurationError("a SecondaryTask gives keep_lower and keep_upper, or neither")
        keep = [
            np.asarray(b, dtype=float) for b in (self.keep_lower, self.keep_upper) if b is not None
        ]
        if any(b.shape != (3,) for b in keep):
            raise ConfigurationError("a SecondaryTask's keep_lower and keep_upper are (3,) each")
        if not all(np.isfinite(a).all() for a in (L, e, *keep)):
            raise ConfigurationError("a SecondaryTask's numbers must be finite")
        return SecondaryTask(L, e, *(keep or (None, None)))


class IBVSController:
    """Image-based visual servoing of the laparoscope as a QP (qpsolvers).

    Args:
        arm: The arm model (a new :class:`~lapctl.kinematics.LaparoscopeArm` by default).
        intrinsics: Camera intrinsics (``CameraIntrinsics(128, 128)`` by default).
            The features are those of its pinhole camera; a lens on it is the
            calibration that the IBVS policies' default tracker source
            undistorts with.
        marker_diameter_m: Diameter of the circular marker (sets the depth estimate).
        gain: Feature-error gain ``k`` in (0, 1].
        damping: Damping ``λ`` >= 0 on the step-normalised joint step.
        weights: Positive weights ``W`` of the errors in ``(x, y, log size)``.
        step_limits: Largest per-step ``|Δq|`` of each active joint; a 0 holds the joint.
        limits: The hard limits; ``None`` means ``[JointPositionLimit(arm),
            TissueClearanceLimit()]``, and ``HorizonLimit(arm, horizon_bound_deg)``
            when roll is free (``step_limits[2] > 0``). Pass a list to add or drop limits.
        horizon_bound_deg: The default limits' bound on the horizon error (degrees,
            :mod:`lapctl.kinematics.horizon`; default 10°) when roll is free;
            ``None`` leaves it out. Not with ``limits``.
        solver: QP solver name, one of :data:`~lapctl.policies.ibvs.qp_solver.QP_SOLVERS`.

    Example:
        >>> import numpy as np
        >>> ctrl = IBVSController()
        >>> q = ctrl.arm.home()
        >>> dq = ctrl.step(q, [0.3, 0.0, 0.15], [0.0, 0.0, 0.15])   # marker right of centre
        >>> bool(abs(dq[0]) > 0 or abs(dq[1]) > 0), float(dq[2])
        (True, 0.0)
        >>> bool(np.all(np.abs(dq) <= ctrl.step_limits + 1e-12))
        True
    """

    def __init__(
        self,
        arm: LaparoscopeArm | None = None,
        *,
        intrinsics: CameraIntrinsics | None = None,
        marker_diameter_m: float = MARKER_DIAMETER_M,
        gain: float = 0.8,
        damping: float = 1e-3,
        weights: ArrayLike = (1.0, 1.0, 1.0),
        step_limits: ArrayLike = STEP_LIMITS,
        limits: Sequence[Limit] | None = None,
        solver: str = DEFAULT_QP_SOLVER,
        horizon_bound_deg: float | None = HORIZON_BOUND_DEG,
    ) -> None:
        self.arm = arm if arm is not None else LaparoscopeArm()
        if not isinstance(self.arm, LaparoscopeArm):
            raise ConfigurationError(f"arm must be a LaparoscopeArm, got {arm!r}")
        self.interaction = FeatureInteraction(intrinsics, marker_diameter_m)
        self.gain = g = unit_gain(gain)
        self.damping = lam = nonnegative(damping, "damping")
        w = as_finite_vector(weights, 3, "weights")
        if np.any(w <= 0):
            raise ConfigurationError(f"weights must be > 0, got {w.tolist()}")
        self.weights = w
        s = as_finite_vector(step_limits, self.arm.n_active, "step_limits")
        if np.any(s < 0):
            raise ConfigurationError(f"step_limits must be >= 0, got {s.tolist()}")
        self.step_limits = s
        self.free = np.flatnonzero(s > 0)
        if self.free.size == 0:
            raise ConfigurationError("step_limits hold every joint; nothing to control")
        if limits is None:
            limits = [JointPositionLimit(self.arm), TissueClearanceLimit()]
            if s[2] > 0 and horizon_bound_deg is not None:
                limits.append(HorizonLimit(self.arm, horizon_bound_deg))
        elif horizon_bound_deg not in (None, HORIZON_BOUND_DEG):
            raise ConfigurationError(
                "horizon_bound_deg sets the default limits; with limits= add a HorizonLimit"
            )
        for lim in limits:
            if not isinstance(lim, Limit):
                raise ConfigurationError(
                    "limits must provide compute_qp_bounds and compute_qp_inequalities, "
                    f"got {lim!r}"
                )
        self.limits: list[Limit] = list(limits)
        self.solver = check_solver(solver)
        # Prebuilt pieces of the hot path.
        self._scale = s[self.free]
        self._n_free = self.free.size
        # Δq = S u: S (4, n_free) selects the free joints and scales by their step limits.
        self._select = np.zeros((self.arm.n_active, self._n_free))
        self._select[self.free, np.arange(self._n_free)] = self._scale
        self._select_inv = np.zeros_like(self._select)
        self._select_inv[self.free, np.arange(self._n_free)] = 1.0 / self._scale
        self._sqrt_w_col = np.sqrt(w)[:, None]
        self._gain_sqrt_w = g * np.sqrt(w)
        self._lam_eye = lam * np.eye(self._n_free)
        self._ones = np.ones(self._n_free)
        self._ones.setflags(write=False)
        self._minus_ones = -self._ones
        self._minus_ones.setflags(write=False)
        # An oblique scope: the shaft's pose from the camera's (one rigid body).
        self._camera_T_shaft: np.ndarray | None = None
        if self.arm.scope_angle_deg != 0:
            home = self.arm.home()
            self._camera_T_shaft = np.linalg.inv(self.arm.camera_pose(home)) @ self.arm.shaft_pose(
                home
            )

    def task_jacobian(self, q: ArrayLike, features: ArrayLike) -> np.ndarray:
        """``L J`` (3, 4): the derivative of ``(x, y, log size)`` with respect to ``q``."""
        f = as_finite_vector(features, 3, "features")
        return self.interaction.matrix(f) @ self.arm.camera_jacobian(q)

    def solve(
        self,
        q: ArrayLike,
        features: ArrayLike,
        target: ArrayLike,
        *,
        world_T_instrument: np.ndarray | None = None,
        secondary: SecondaryTask | None = None,
    ) -> IBVSSolution:
        r"""Solve one control step.

        Args:
            q: Active joint configuration (4,).
            features: Measured ``(x, y, size)``.
            target: Target ``(x*, y*, size*)``.
            world_T_instrument: Instrument pose for clearance limits (oracle only).
            secondary: A soft secondary task (:class:`SecondaryTask`: the
                pair's in-view term with a focus,
                :class:`~lapctl.policies.ibvs.in_view.InViewTerm`), with the
                box it keeps the primary features in. ``None``: none.

        Raises:
            KinematicsError: For a ``q`` of the wrong shape or with NaN.
            ConfigurationError: For bad features or target.
            SolverError: When the QP solver fails.
        """
        x, y, size = _three(features, "features")
        tx, ty, tsize = _three(target, "target")
        if not (size > 0.0 and tsize > 0.0):
            raise ConfigurationError(f"feature sizes must be > 0, got {size} and target {tsize}")
        e = np.array([x - tx, y - ty, math.log(size / tsize)])
        qv = as_finite_vector(q, self.arm.n_active, "q (a joint reading)", KinematicsError)
        if not (np.abs(qv) < 1e3).all():  # no joint reading is this large (rad or m)
            raise KinematicsError(f"q (a joint reading) must have |q| < 1e3, got {qv.tolist()}")
        pose, J = self.arm.camera_pose_and_jacobian(qv)  # one forward pass
        LJ = self.interaction.matrix_unchecked(x, y, size) @ J
        WB = self._sqrt_w_col * (LJ @ self._select)  # W^½ d s / d u
        P = WB.T @ WB + self._lam_eye
        c = WB.T @ (self._gain_sqrt_w * e)
        if secondary is not None:
            secondary = secondary.checked()
            B = (secondary.matrix @ J) @ self._select
            P += B.T @ B
            c += B.T @ (self.gain * secondary.error)
        # Same minimiser, unit-sized Hessian: solver tolerances become meaningful.
        scale = self._n_free / (P.trace() + 1e-12)
        P *= scale
        c *= scale
        lb = self._minus_ones
        ub = self._ones
        shaft = None if self._camera_T_shaft is None else pose @ self._camera_T_shaft
        state = ArmState(qv, pose, J, world_T_instrument, shaft)
        G_rows: list[np.ndarray] = []
        h_rows: list[np.ndarray] = []
        for lim in self.limits:
            box = lim.compute_qp_bounds(state)
            if box is not None:
                lb = np.maximum(lb, box.lower @ self._select_inv)
                ub = np.minimum(ub, box.upper @ self._select_inv)
            rows = lim.compute_qp_inequalities(state)
            if rows is not None:
                Gu = rows.G @ self._select
                # Unit rows: the solvers' tolerances then mean the same for every limit.
                norms = np.sqrt((Gu * Gu).sum(axis=1))
                norms[norms == 0.0] = 1.0
                G_rows.append(Gu / norms[:, None])
                h_rows.append(rows.h / norms)
        if secondary is not None and secondary.keep_lower is not None:
            assert secondary.keep_upper is not None  # noqa: S101 - both or neither
            A = LJ @ self._select  # the primary's next error: e + A u
            Gk = np.vstack([A, -A])
            hk = np.concatenate([secondary.keep_upper - e, e - secondary.keep_lower])
            norms = np.sqrt((Gk * Gk).sum(axis=1))
            norms[norms == 0.0] = 1.0
            G_rows.append(Gk / norms[:, None])
            h_rows.append(hk / norms)
        G = h = None
        if G_rows:
            G = np.vstack(G_rows)
            h = np.concatenate(h_rows)
            # A row the box cannot satisfy is relaxed to (nearly) the best the box
            # allows, keeping a sliver of the row's range so the QP stays well posed.
            low_end = np.minimum(G * lb, G * ub).sum(axis=1)
            span = (np.abs(G) * (ub - lb)).sum(axis=1)
            np.maximum(h, low_end + _RELAX * span + 1e-12, out=h)
        u = solve_qp(P, c, G, h, lb, ub, self.solver)
        np.minimum(np.maximum(u, lb, out=u), ub, out=u)
        dq = self._select @ u
        return IBVSSolution(dq, u, e, LJ)

    def step(
        self,
        q: ArrayLike,
        features: ArrayLike,
        target: ArrayLike,
        *,
        world_T_instrument: np.ndarray | None = None,
    ) -> np.ndarray:
        """Joint step ``Δq`` (4,) for measured ``features`` and ``target`` (see :meth:`solve`)."""
        return self.solve(q, features, target, world_T_instrument=world_T_instrument).dq
