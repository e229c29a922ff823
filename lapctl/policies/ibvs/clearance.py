r"""Linearised coal clearance constraints: scope to tissue, scope to instrument.

The distance :math:`d(q)` from the scope shaft to an obstacle (coal, the geometry of
:class:`~lapctl.kinematics.CollisionModel`) is linearised with coal's witness point
:math:`r` on the scope and the separation direction :math:`n` (camera frame),

.. math::

    \nabla_q d = n^\top J_v + (r \times n)^\top J_\omega ,

into the velocity damper :math:`\nabla_q d\, \Delta q \ge \xi\,(d_{\min} - d)`. The
row is left out while the clearance exceeds the margin by more than ``activation_m``.

The shapes are posed by the shaft (``ArmState.world_T_shaft``, which differs
from the camera for an oblique scope, :class:`~lapctl.policies.ibvs.limits.ArmState`);
the gradient is taken in the camera frame with the camera Jacobian (the shaft
and the camera move as one body).
"""

from __future__ import annotations

import numpy as np

from lapctl._validation import positive
from lapctl.errors import ConfigurationError
from lapctl.kinematics.collision import (
    INSTRUMENT_LENGTH_M,
    INSTRUMENT_RADIUS_M,
    SCOPE_LENGTH_M,
    SCOPE_RADIUS_M,
    ScopeShapes,
)
from lapctl.policies.ibvs.limits import ArmState, QPBounds, QPInequalities

__all__ = ["TissueClearanceLimit", "InstrumentClearanceLimit"]

_UP = np.array([0.0, 0.0, 1.0])  # the tissue plane's normal


def unit_gain(value: float) -> float:
    """``value`` as a gain in (0, 1] (ConfigurationError else)."""
    g = positive(value, "gain")
    if g > 1.0:
        raise ConfigurationError(f"gain must be in (0, 1], got {value}")
    return g


def nonnegative(value: float, name: str) -> float:
    """``value`` as a finite float >= 0, not a bool (ConfigurationError else)."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = float("nan")
    if isinstance(value, bool) or not (np.isfinite(v) and v >= 0.0):
        raise ConfigurationError(f"{name} must be a finite number >= 0, got {value!r}")
    return v


class _ScopeClearance:
    """Shared machinery: the coal shapes (tight GJK) and the gradient row."""

    scope_radius_m = SCOPE_RADIUS_M
    scope_length_m = SCOPE_LENGTH_M
    instrument_radius_m = INSTRUMENT_RADIUS_M
    instrument_length_m = INSTRUMENT_LENGTH_M
    #: Height of the tissue plane ``z = tissue_height_m`` (world).
    tissue_height_m = 0.0

    def __init__(
        self, margin_m: float = 0.005, activation_m: float = 0.03, gain: float = 1.0
    ) -> None:
        self.margin_m = nonnegative(margin_m, "margin_m")
        self.activation_m = nonnegative(activation_m, "activation_m")
        self.gain = unit_gain(gain)
        # Tight GJK: the witness points (hence the gradient) are as exact as the distance.
        self._shapes = ScopeShapes(
            self.scope_radius_m,
            self.scope_length_m,
            self.instrument_radius_m,
            self.instrument_length_m,
            self.tissue_height_m,
            tolerance=1e-10,
        )

    @staticmethod
    def _shaft(state: ArmState) -> np.ndarray:
        """The pose the shapes are posed by: the shaft's (the camera's for a 0° scope)."""
        return state.world_T_camera if state.world_T_shaft is None else state.world_T_shaft

    def _row(
        self, state: ArmState, distance_m: float, witness_world: np.ndarray, n_world: np.ndarray
    ) -> QPInequalities:
        T = state.world_T_camera
        R = T[:3, :3]
        r = R.T @ (witness_world - T[:3, 3])
        n = R.T @ n_world
        J = state.camera_jacobian
        grad = n @ J[:3] + np.cross(r, n) @ J[3:]
        # grad·Δq ≥ ξ (margin − d)   <=>   −grad·Δq ≤ ξ (d − margin)
        return QPInequalities(-grad[None, :], np.array([self.gain * (distance_m - self.margin_m)]))

    def compute_qp_bounds(self, state: ArmState) -> QPBounds | None:
        """No box (the limit is an inequality)."""
        return None


class TissueClearanceLimit(_ScopeClearance):
    """Keep the scope at least ``margin_m`` above the tissue plane (linearised, coal).

    Args:
        margin_m: Smallest allowed scope-to-tissue distance (m).
        activation_m: The row is added only while the distance is below
            ``margin_m + activation_m``.
        gain: Velocity-damper gain ξ in (0, 1].

    Example:
        >>> from lapctl.kinematics import LaparoscopeArm
        >>> arm = LaparoscopeArm()
        >>> q = arm.home(); q[3] = 0.14                 # tip 10 mm above the tissue
        >>> T, J = arm.camera_pose_and_jacobian(q)
        >>> rows = TissueClearanceLimit(margin_m=0.005).compute_qp_inequalities(
        ...     ArmState(q, T, J))
        >>> (rows.G.round(3) + 0.0).tolist(), rows.h.round(4).tolist()   # insert <= 5 mm
        ([[0.0, 0.0, 0.0, 1.0]], [0.005])
    """

    def distance_m(self, world_T_camera: np.ndarray) -> float:
        """Signed scope-to-tissue distance (m) at camera pose ``world_T_camera`` (coal)."""
        return self._shapes.to_tissue(world_T_camera)[0]

    def compute_qp_inequalities(self, state: ArmState) -> QPInequalities | None:
        """One row ``∇d·Δq ≥ ξ (margin − d)`` near the tissue, else ``None``."""
        T = self._shaft(state)
        # Cheap lower bound first: the lowest point of the shaft is at an end disc.
        tip_z = T[2, 3]
        back_z = tip_z - self.scope_length_m * T[2, 2]
        lowest = min(tip_z, back_z) - self.scope_radius_m - self.tissue_height_m
        if lowest > self.margin_m + self.activation_m:
            return None
        d, result = self._shapes.to_tissue(T)
        if d > self.margin_m + self.activation_m:
            return None
        return self._row(state, d, np.asarray(result.getNearestPoint1()), _UP)


class InstrumentClearanceLimit(_ScopeClearance):
    """Keep the scope at least ``margin_m`` from the instrument shaft (linearised, coal).

    The instrument pose is ground truth (``info["world_T_instrument"]``), so only the
    oracle controller uses this limit by default; without a pose the limit is inactive.

    Args:
        margin_m: Smallest allowed scope-to-instrument distance (m).
        activation_m: The row is added only while the distance is below
            ``margin_m + activation_m``.
        gain: Velocity-damper gain ξ in (0, 1].
    """

    def distance_m(self, world_T_camera: np.ndarray, world_T_instrument: np.ndarray) -> float:
        """Scope-to-instrument distance (m) at the given poses (coal)."""
        return self._shapes.to_instrument(world_T_camera, world_T_instrument)[0]

    def compute_qp_inequalities(self, state: ArmState) -> QPInequalities | None:
        """One row ``∇d·Δq ≥ ξ (margin − d)`` near the instrument, else ``None``."""
        if state.world_T_instrument is None:
            return None
        d, result = self._shapes.to_instrument(self._shaft(state), state.world_T_instrument)
        if d > self.margin_m + self.activation_m:
            return None
        p1 = np.asarray(result.getNearestPoint1())
        p2 = np.asarray(result.getNearestPoint2())
        gap = p1 - p2
        norm = float(np.linalg.norm(gap))
        # coal's normal points from the scope to the instrument; d grows along -normal.
        n = gap / norm if norm > 1e-12 else -np.asarray(result.normal)
        return self._row(state, d, p1, n)
