"""Hard limits of the IBVS-QP: objects in a list, each adding bounds or inequalities.

Following pink's design, a limit is an object the controller asks for QP rows at
every step; which limits apply is a choice of list, not a flag. A limit returns
either a box on the joint step ``Δq`` (:meth:`Limit.compute_qp_bounds`) or linear
inequalities ``G Δq ≤ h`` (:meth:`Limit.compute_qp_inequalities`), or ``None``
when it does not constrain the step at this state. Both are over all four active
joints; the controller removes the joints it holds (joint7).
"""

from __future__ import annotations

from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np

from lapctl.errors import ConfigurationError
from lapctl.kinematics.arm import LaparoscopeArm
from lapctl.kinematics.horizon import (
    horizon_error_rad,
    horizon_jacobian,
    horizon_reference_up,
)
from lapctl.task import HORIZON_BOUND_DEG

__all__ = [
    "ArmState",
    "QPBounds",
    "QPInequalities",
    "Limit",
    "JointPositionLimit",
    "HorizonLimit",
]


class ArmState(NamedTuple):
    """What a limit may read at one control step (the controller computes it once).

    Fields:
        q: Active joint configuration (4,).
        world_T_camera: 4×4 pose of ``camera_optical`` at ``q``.
        camera_jacobian: (6, 4) camera Jacobian at ``q``, camera frame, rows ``[v; ω]``.
        world_T_instrument: 4×4 instrument pose when known (oracle only), else ``None``.
        world_T_shaft: 4×4 pose of ``scope_link`` (tip, ``z`` along the shaft) for an
            oblique scope; ``None`` where it is the camera pose (a 0° scope).
    """

    q: np.ndarray
    world_T_camera: np.ndarray
    camera_jacobian: np.ndarray
    world_T_instrument: np.ndarray | None = None
    world_T_shaft: np.ndarray | None = None


class QPBounds(NamedTuple):
    """Box ``lower ≤ Δq ≤ upper`` on the joint step (4,) each."""

    lower: np.ndarray
    upper: np.ndarray


class QPInequalities(NamedTuple):
    """Rows ``G Δq ≤ h``: ``G`` (m, 4), ``h`` (m,)."""

    G: np.ndarray
    h: np.ndarray


@runtime_checkable
class Limit(Protocol):
    """A hard constraint on the joint step of one control cycle."""

    def compute_qp_bounds(self, state: ArmState) -> QPBounds | None:
        """Box on ``Δq`` at ``state``, or ``None``."""
        ...

    def compute_qp_inequalities(self, state: ArmState) -> QPInequalities | None:
        """Inequalities on ``Δq`` at ``state``, or ``None``."""
        ...


class JointPositionLimit:
    """Keep ``q + Δq`` within the arm's joint limits.

    The box always contains ``Δq = 0``: a configuration already outside a limit
    (by the simulator's numerical slack) may not move further out but is not forced
    back, so this limit never makes the QP infeasible.

    Args:
        arm: The arm whose ``lower`` and ``upper`` limits apply.

    Example:
        >>> import numpy as np
        >>> from lapctl.kinematics import LaparoscopeArm
        >>> arm = LaparoscopeArm()
        >>> q = arm.home(); q[3] = arm.upper[3]          # fully inserted
        >>> b = JointPositionLimit(arm).compute_qp_bounds(
        ...     ArmState(q, np.eye(4), np.zeros((6, 4))))
        >>> float(b.upper[3])
        0.0
    """

    def __init__(self, arm: LaparoscopeArm) -> None:
        self.lower = arm.lower
        self.upper = arm.upper

    def compute_qp_bounds(self, state: ArmState) -> QPBounds:
        """Box ``[min(lower - q, 0), max(upper - q, 0)]``."""
        q = state.q
        return QPBounds(np.minimum(self.lower - q, 0.0), np.maximum(self.upper - q, 0.0))

    def compute_qp_inequalities(self, state: ArmState) -> None:
        """No inequalities (the limit is a box)."""
        return None


class HorizonLimit:
    r"""Keep the horizon error within ``±bound_deg``, linearised: :math:`|h + J_h \Delta q| \le b`.

    :math:`h` and :math:`J_h` are :func:`~lapctl.kinematics.horizon.horizon_error_rad`
    and :func:`~lapctl.kinematics.horizon.horizon_jacobian` about the reference up
    direction of ``arm`` (its image up at home). Two rows,
    :math:`J_h \Delta q \le b - h` and :math:`-J_h \Delta q \le b + h`; none where the
    horizon is undefined. A state already beyond the bound asks for the way back
    (the controller relaxes a row the step box cannot meet).

    Args:
        arm: The scope model (its home defines the reference up).
        bound_deg: The bound (degrees), > 0; default
            :data:`~lapctl.task.HORIZON_BOUND_DEG` (10°).

    Example:
        >>> import numpy as np
        >>> from lapctl.kinematics import LaparoscopeArm
        >>> arm = LaparoscopeArm()
        >>> q = arm.home(); q[2] = np.deg2rad(-8.0)          # rolled: horizon +8 degrees
        >>> T, J = arm.camera_pose_and_jacobian(q)
        >>> rows = HorizonLimit(arm).compute_qp_inequalities(ArmState(q, T, J))
        >>> np.rad2deg(rows.h).round(6).tolist()              # 2 more one way, 18 the other
        [2.0, 18.0]
    """

    def __init__(self, arm: LaparoscopeArm, bound_deg: float = HORIZON_BOUND_DEG) -> None:
        try:
            b = float(bound_deg)
        except (TypeError, ValueError):
            b = float("nan")
        if isinstance(bound_deg, bool) or not (np.isfinite(b) and 0.0 < b < 180.0):
            raise ConfigurationError(
                f"horizon bound_deg must be a number in (0, 180) degrees, got {bound_deg!r}"
            )
        self.bound_deg = b
        self._bound = float(np.deg2rad(b))
        self.reference_up = horizon_reference_up(arm)

    def compute_qp_bounds(self, state: ArmState) -> None:
        """No box (the limit is an inequality)."""
        return None

    def compute_qp_inequalities(self, state: ArmState) -> QPInequalities | None:
        """The two rows at ``state`` (``None`` where the horizon is undefined)."""
        h = horizon_error_rad(state.world_T_camera, self.reference_up)
        if h != h:
            return None
        g = horizon_jacobian(state.world_T_camera, state.camera_jacobian, self.reference_up)
        return QPInequalities(np.vstack([g, -g]), np.array([self._bound - h, self._bound + h]))
