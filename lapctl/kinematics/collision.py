"""Distance queries with coal: scope to instrument, scope tip to tissue.

The scope and the instrument shaft are modelled as cylinders of their real
radius and length; the tissue as the half-space below a plane. Distances are
signed for the tissue (negative means the scope tip is inside the tissue).
"""

from __future__ import annotations

from typing import NamedTuple

import coal
import numpy as np
from numpy.typing import ArrayLike

from lapctl._validation import as_real_array, is_number
from lapctl.assets.urdf_builder import SCOPE_LENGTH_M, SCOPE_RADIUS_M
from lapctl.errors import KinematicsError
from lapctl.kinematics.arm import ScopeArm

__all__ = [
    "CollisionModel",
    "Clearances",
    "ScopeShapes",
    "SCOPE_RADIUS_M",
    "SCOPE_LENGTH_M",
    "triangle_mesh",
    "TISSUE_MARGIN_M",
]

#: Smallest clearance (m) of the scope from the tissue: the envs refuse closer motions and the
#: software RCM (:class:`~lapctl.kinematics.rcm_follower.TissueClearance`) keeps it.
TISSUE_MARGIN_M = 0.005

INSTRUMENT_RADIUS_M = 0.0025
INSTRUMENT_LENGTH_M = 0.38


class Clearances(NamedTuple):
    """Distances (m) from the scope to what it must not touch."""

    scope_to_instrument_m: float
    scope_to_tissue_m: float


def _transform(R: np.ndarray, t: np.ndarray) -> coal.Transform3s:
    tf = coal.Transform3s()
    tf.setRotation(np.ascontiguousarray(R))
    tf.setTranslation(np.ascontiguousarray(t))
    return tf


_IDENTITY = coal.Transform3s()


def triangle_mesh(vertices: ArrayLike, triangles: ArrayLike) -> coal.BVHModelOBBRSS:
    """A coal triangle mesh (for :meth:`CollisionModel.scope_to_mesh`), e.g. the cavity floor.

    Args:
        vertices: (N, 3) points (m).
        triangles: (M, 3) 0-based vertex indices.

    Raises:
        KinematicsError: Arrays of another shape, non-finite points, or indices
            outside the vertices.
    """
    try:
        v = np.array(vertices, dtype=float)
        t = np.array(triangles, dtype=np.int64)
    except (TypeError, ValueError) as exc:
        raise KinematicsError("vertices and triangles must be numeric arrays") from exc
    if v.ndim != 2 or v.shape[1] != 3 or not len(v) or not np.isfinite(v).all():
        raise KinematicsError(f"vertices must be finite, of shape (N, 3), got {v.shape}")
    if t.ndim != 2 or t.shape[1] != 3 or not len(t) or t.min() < 0 or t.max() >= len(v):
        raise KinematicsError(
            f"triangles must be (M, 3) indices into the {len(v)} vertices, got shape {t.shape}"
        )
    mesh = coal.BVHModelOBBRSS()
    mesh.beginModel(len(t), len(v))
    mesh.addVertices(v)
    mesh.addTriangles(t)
    mesh.endModel()
    return mesh


class ScopeShapes:
    """The coal shapes of :class:`CollisionModel` (and the IBVS clearance limits), posed by camera.

    Arguments as :class:`CollisionModel`'s (not checked here), and ``tolerance``:
    coal's GJK and EPA tolerance (``None``: coal's default).
    """

    def __init__(
        self,
        scope_radius_m: float,
        scope_length_m: float,
        instrument_radius_m: float,
        instrument_length_m: float,
        tissue_height_m: float,
        tolerance: float | None = None,
    ) -> None:
        self.scope = coal.Cylinder(scope_radius_m, scope_length_m)
        self.scope_half_m = scope_length_m / 2.0
        self.instrument = coal.Cylinder(instrument_radius_m, instrument_length_m)
        self.instrument_half_m = instrument_length_m / 2.0
        self.tissue = coal.Halfspace(np.array([0.0, 0.0, 1.0]), tissue_height_m)
        self.request = coal.DistanceRequest()
        if tolerance is not None:
            self.request.gjk_tolerance = self.request.epa_tolerance = tolerance

    def _distance(
        self, world_T_camera: np.ndarray, shape: object, tf: coal.Transform3s
    ) -> tuple[float, coal.DistanceResult]:
        # The shaft extends back from the tip (the camera) along -z of the camera:
        # for an oblique scope pass the shaft's pose (ScopeArm.shaft_pose), whose
        # z is the shaft; for a 0-degree scope the two are the same.
        R = world_T_camera[:3, :3]
        tf_scope = _transform(R, world_T_camera[:3, 3] - self.scope_half_m * R[:, 2])
        result = coal.DistanceResult()
        d = coal.distance(self.scope, tf_scope, shape, tf, self.request, result)
        return float(d), result

    def to_tissue(self, world_T_camera: np.ndarray) -> tuple[float, coal.DistanceResult]:
        """Signed scope-to-tissue distance (m) and coal's result (witness points, normal)."""
        return self._distance(world_T_camera, self.tissue, _IDENTITY)

    def to_instrument(
        self, world_T_camera: np.ndarray, world_T_instrument: np.ndarray
    ) -> tuple[float, coal.DistanceResult]:
        """Scope-to-instrument distance (m) and coal's result (scope first)."""
        R = world_T_instrument[:3, :3]
        # The shaft extends from the tip frame along +z (out of the patient).
        tf = _transform(R, world_T_instrument[:3, 3] + self.instrument_half_m * R[:, 2])
        return self._distance(world_T_camera, self.instrument, tf)


_EYE3, _BOTTOM = np.eye(3), np.array([0.0, 0.0, 0.0, 1.0])
_ROTATION_TOL, _BOTTOM_TOL = 1e-6 + 1e-5 * _EYE3, 1e-9 + 1e-5 * _BOTTOM


def _check_pose(T: ArrayLike, name: str) -> np.ndarray:
    """``T`` as a new 4x4 rigid transform (rotation block, bottom row 0 0 0 1), else KinematicsError."""
    arr = as_real_array(T, name, KinematicsError, what="a 4x4 numeric matrix")
    if arr.shape != (4, 4) or not np.all(np.isfinite(arr)):
        raise KinematicsError(
            f"{name} must be a finite 4x4 homogeneous matrix, got shape {arr.shape}"
        )
    R = arr[:3, :3]
    # np.allclose's test (atol, and rtol 1e-5 of the expected value), written out: it runs
    # at every step, and np.allclose's generality costs more than the check itself
    if not (np.abs(R @ R.T - _EYE3) <= _ROTATION_TOL).all() or np.linalg.det(R) < 0:
        raise KinematicsError(f"{name} rotation block is not a rotation matrix")
    if not (np.abs(arr[3] - _BOTTOM) <= _BOTTOM_TOL).all():
        raise KinematicsError(f"{name} bottom row must be (0, 0, 0, 1), got {arr[3].tolist()}")
    return arr


class CollisionModel:
    """coal geometry of the scope shaft, the instrument shaft and the tissue plane.

    Args:
        arm: The arm holding the scope (any :class:`~lapctl.kinematics.arm.ScopeArm`);
            the shaft is posed by its ``scope_link`` (tip at the camera).
        tissue_height_m: Height of the tissue plane ``z = tissue_height_m``.
        scope_radius_m: Radius of the scope shaft.
        scope_length_m: Length of the scope shaft.
        instrument_radius_m: Radius of the instrument shaft.
        instrument_length_m: Length of the instrument from tip to proximal end.

    Example:
        >>> from lapctl.kinematics import LaparoscopeArm
        >>> arm = LaparoscopeArm()
        >>> cm = CollisionModel(arm)
        >>> round(cm.scope_to_tissue(arm.home()), 4)   # tip at z = 0.10 m
        0.1
    """

    def __init__(
        self,
        arm: ScopeArm,
        tissue_height_m: float = 0.0,
        scope_radius_m: float = SCOPE_RADIUS_M,
        scope_length_m: float = SCOPE_LENGTH_M,
        instrument_radius_m: float = INSTRUMENT_RADIUS_M,
        instrument_length_m: float = INSTRUMENT_LENGTH_M,
    ) -> None:
        for name, v in (
            ("scope_radius_m", scope_radius_m),
            ("scope_length_m", scope_length_m),
            ("instrument_radius_m", instrument_radius_m),
            ("instrument_length_m", instrument_length_m),
        ):
            if not (is_number(v) and np.isfinite(v) and v > 0):
                raise KinematicsError(f"{name} must be a number > 0, got {v!r}")
        if not isinstance(arm, ScopeArm):
            raise KinematicsError(f"arm must be a LaparoscopeArm or another ScopeArm, got {arm!r}")
        if not (is_number(tissue_height_m) and np.isfinite(tissue_height_m)):
            raise KinematicsError(
                f"tissue_height_m must be a finite number, got {tissue_height_m!r}"
            )
        self.arm = arm
        self.tissue_height_m = float(tissue_height_m)
        self._shapes = ScopeShapes(
            scope_radius_m,
            scope_length_m,
            instrument_radius_m,
            instrument_length_m,
            self.tissue_height_m,
        )

    def scope_to_tissue(self, q: ArrayLike) -> float:
        """Signed distance (m) from the scope to the tissue half-space."""
        return self._shapes.to_tissue(self.arm.shaft_pose(q))[0]

    def scope_to_mesh(
        self, q: ArrayLike, mesh: coal.BVHModelOBBRSS, offset_m: ArrayLike = (0.0, 0.0, 0.0)
    ) -> float:
        """Distance (m) from the scope to a :func:`triangle_mesh` translated by ``offset_m``.

        For a tissue that is not a plane (scenario D's cavity floor, moved by
        breathing). Negative when the scope is inside the mesh's surface (the
        penetration depth).
        """
        o = np.asarray(offset_m, dtype=float)
        if o.shape != (3,) or not np.isfinite(o).all():
            raise KinematicsError(f"offset_m must be a finite 3-vector, got {offset_m!r}")
        tf = coal.Transform3s()
        tf.setTranslation(o)
        return self._shapes._distance(self.arm.shaft_pose(q), mesh, tf)[0]

    def scope_to_instrument(self, q: ArrayLike, world_T_instrument: ArrayLike) -> float:
        """Distance (m) between the scope and the instrument shaft.

        Args:
            q: Active joint configuration.
            world_T_instrument: 4×4 pose of the instrument tip frame (z along the
                shaft, pointing out of the patient), as in ``instrument.urdf``.
        """
        T_i = _check_pose(world_T_instrument, "world_T_instrument")
        return self._shapes.to_instrument(self.arm.shaft_pose(q), T_i)[0]

    def clearances(self, q: ArrayLike, world_T_instrument: ArrayLike) -> Clearances:
        """Both distances at once."""
        return Clearances(self.scope_to_instrument(q, world_T_instrument), self.scope_to_tissue(q))
