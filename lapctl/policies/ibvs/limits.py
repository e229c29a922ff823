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

from lapctl.kinematics.arm import LaparoscopeArm

__all__ = ["ArmState", "QPBounds", "QPInequalities", "Limit", "JointPositionLimit"]


class ArmState(NamedTuple):
    """What a limit may read at one control step (the controller computes it once).

    Fields:
        q: Active joint configuration (4,).
        world_T_camera: 4×4 pose of ``camera_optical`` at ``q``.
        camera_jacobian: (6, 4) camera Jacobian at ``q``, camera frame, rows ``[v; ω]``.
        world_T_instrument: 4×4 instrument pose when known (oracle only), else ``None``.
    """

    q: np.ndarray
    world_T_camera: np.ndarray
    camera_jacobian: np.ndarray
    world_T_instrument: np.ndarray | None = None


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
