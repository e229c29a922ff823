"""Capsule distances of a serial arm holding a scope (coal): self-collision and the tissue.

Each link of a :class:`~lapctl.kinematics.SerialArm` is a capsule from its
joint's origin to the next joint's origin (:attr:`SerialArm.capsules`), the
scope a thin capsule along its shaft. :class:`ArmCollisionModel` measures
with coal the distance of every pair of capsules that are not neighbours in
the chain (three links apart or more, and apart at home), the distance of
every capsule from the tissue, and gives the witness points and normals that
:class:`~lapctl.kinematics.RcmFollower` linearises. The base's capsule does
not move and stands beside the patient: it is left out of the tissue distances.

The tissue is a :class:`~lapctl.kinematics.TissueSurface`: the plane ``z =
tissue_height_m`` (the default; coal's half-space, exact) or a height field
such as scenario D's cavity floor (:meth:`ArmCollisionModel.set_tissue`),
whose distances are the tangent-plane approximation of
:func:`~lapctl.kinematics.tissue_surface.surface_distances` at points sampled
along each capsule's axis (less its radius).
"""

from __future__ import annotations

from typing import NamedTuple

import coal
import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from lapctl._validation import is_number
from lapctl.errors import KinematicsError
from lapctl.kinematics.serial_arm import SerialArm
from lapctl.kinematics.tissue_surface import (
    DEFAULT_REFINE,
    TabulatedSurface,
    TissuePlane,
    TissueSurface,
    _distances,
    half_extent,
    surface_distances,
    tissue_surface,
)

__all__ = ["ArmClearances", "ArmCollisionModel", "PairDistance", "TissuePoint"]

#: Capsules at most this far apart in the chain are neighbours (never checked).
_NEIGHBOURS = 2
#: Height field: the spacing (m) of the points sampled along a link's axis and the scope's.
_LINK_SPACING_M = 0.01
_SCOPE_SPACING_M = 0.004
#: ... and along every capsule for :meth:`ArmCollisionModel.tissue_distances` (the report).
_REPORT_SPACING_M = 0.001


class ArmClearances(NamedTuple):
    """Smallest distances (m) at one configuration: from the tissue, and between link pairs."""

    tissue_m: float
    self_m: float
    closest_pair: tuple[str, str]


class TissuePoint(NamedTuple):
    """A capsule's point nearest the tissue: ``distance_m`` (less the radius) along ``normal``.

    ``point`` (world, m) is on the capsule's axis and moves with capsule
    ``capsule``; ``normal`` is the tissue's unit normal there (``+z`` for a plane).
    """

    capsule: int
    point: np.ndarray
    distance_m: float
    normal: np.ndarray


class PairDistance(NamedTuple):
    """The distance of two capsules and their witness points (world, m)."""

    i: int
    j: int
    distance_m: float
    point_i: np.ndarray
    point_j: np.ndarray


_UP = np.array([0.0, 0.0, 1.0])


def _fractions(length_m: float, spacing_m: float) -> np.ndarray:
    """Fractions (m, 1) of a segment of ``length_m`` at most ``spacing_m`` apart, ends included."""
    count = max(2, int(np.ceil(length_m / spacing_m)) + 1)
    return np.linspace(0.0, 1.0, count)[:, None]


def _axis_points(a: np.ndarray, b: np.ndarray, spacing_m: float) -> np.ndarray:
    """Points from ``a`` to ``b`` (both included), at most ``spacing_m`` apart."""
    return a + _fractions(float(np.linalg.norm(b - a)), spacing_m) * (b - a)


def _segment_frame(a: np.ndarray, b: np.ndarray) -> pin.SE3:
    """The placement of a coal capsule (centred, along ``z``) on the segment ``a``–``b``."""
    axis = b - a
    length = float(np.linalg.norm(axis))
    z = axis / length if length > 1e-12 else np.array([0.0, 0.0, 1.0])
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return pin.SE3(np.column_stack([x, np.cross(z, x), z]), (a + b) / 2)


class ArmCollisionModel:
    """coal capsules of a serial arm and its scope, the tissue, and the pairs to check.

    Args:
        arm: The arm.
        tissue_height_m: The tissue plane ``z = tissue_height_m``.
        min_home_gap_m: Pairs of capsules closer than this at the arm's home are
            not checked (they touch by construction: a joint's housing).
        tissue: Another tissue surface (:meth:`set_tissue`; ``None``: the plane).

    Example:
        >>> from lapctl.kinematics import make_arm
        >>> cm = ArmCollisionModel(make_arm("lbr-iiwa"))
        >>> round(float(cm.tissue_distances(cm.arm.home())[-1]), 3)  # the scope: tip at z = 0.10 m
        0.095
        >>> c = cm.clearances(cm.arm.home())
        >>> round(c.tissue_m, 4), round(c.self_m, 3), c.closest_pair   # link 1 is lower, r = 65 mm
        (0.0925, 0.106, ('lbr_iiwa_joint_5', 'scope'))
    """

    def __init__(
        self,
        arm: SerialArm,
        tissue_height_m: float = 0.0,
        min_home_gap_m: float = 0.02,
        *,
        tissue: object = None,
    ) -> None:
        if not isinstance(arm, SerialArm):
            raise KinematicsError(f"arm must be a SerialArm, got {arm!r}")
        for name, v in (("tissue_height_m", tissue_height_m), ("min_home_gap_m", min_home_gap_m)):
            if not (is_number(v) and np.isfinite(v)):
                raise KinematicsError(f"{name} must be a finite number, got {v!r}")
        self.arm = arm
        self.tissue_height_m = float(tissue_height_m)
        caps = arm.capsules
        self.joint_ids = np.array([c.joint_id for c in caps])
        self.radii = np.array([c.radius_m for c in caps])
        self._a = np.array([c.a for c in caps])
        self._b = np.array([c.b for c in caps])
        self._shapes = [coal.Capsule(c.radius_m, float(np.linalg.norm(c.b - c.a))) for c in caps]
        self._local = [_segment_frame(c.a, c.b) for c in caps]
        # The capsules' endpoints as indices into [base, joint origins..., tail, tip].
        m = arm.model
        self._joint_fids = [m.getFrameId(m.names[j]) for j in range(1, m.njoints)]
        self._base = np.array(caps[0].a)
        self._scope_length = float(np.linalg.norm(caps[-1].b - caps[-1].a))
        n_links = m.njoints - 1
        self._ia = np.array([0, *range(1, n_links + 1), n_links + 2])
        self._ib = np.array([*range(1, n_links + 2), n_links + 1])
        if len(self._ia) != len(caps):
            raise KinematicsError(f"{arm!r} has capsules the collision model does not know")
        #: The capsules that move (all but the base): those checked against the tissue.
        self.moving = np.flatnonzero(self.joint_ids > 0)
        self._tissue = coal.Halfspace(np.array([0.0, 0.0, 1.0]), self.tissue_height_m)
        self.tissue: TissueSurface = TissuePlane(self.tissue_height_m)
        self._rows_tissue: TissueSurface = self.tissue
        self._top_m = np.inf
        self._extent: float | None = None
        self._request = coal.DistanceRequest()
        n = len(caps)
        candidates = [(i, j) for i in range(n) for j in range(i + _NEIGHBOURS + 1, n)]
        home = arm.home()
        self._data = arm.model.createData()
        pin.forwardKinematics(arm.model, self._data, home)
        gaps = [self._pair(self._data, i, j).distance_m for i, j in candidates]
        kept = [p for p, g in zip(candidates, gaps, strict=True) if g > min_home_gap_m]
        self.pairs = np.array(kept, dtype=int).reshape(-1, 2)
        # Conservative advancement: reach[m, k] bounds how far a point of capsule k
        # lies from joint m's origin (along the chain), so a motion dq moves capsule
        # j relative to capsule i by at most sum over joints m in (joint_i, joint_j]
        # of reach[m, j] * |dq_m| (a chord is shorter than its arc).
        nv = m.nv
        hop = np.array([np.linalg.norm(m.jointPlacements[j].translation) for j in range(m.njoints)])
        reach = np.zeros((nv + 1, n))
        for k, cap in enumerate(caps):
            own = max(np.linalg.norm(cap.a), np.linalg.norm(cap.b)) + cap.radius_m
            for jm in range(1, cap.joint_id + 1):
                reach[jm, k] = hop[jm + 1 : cap.joint_id + 1].sum() + own
        self._pair_reach = np.zeros((len(self.pairs), nv))
        for row, (i, j) in enumerate(self.pairs):
            lo, hi = sorted((int(self.joint_ids[i]), int(self.joint_ids[j])))
            far = j if self.joint_ids[j] >= self.joint_ids[i] else i
            for jm in range(lo + 1, hi + 1):
                self._pair_reach[row, jm - 1] = reach[jm, far]
        self._ref_q = np.full((len(self.pairs), nv), np.nan)
        self._ref_d = np.zeros(len(self.pairs))
        #: How many pair distances :meth:`near_pairs` had coal measure (a benchmark's count).
        self.pairs_measured = 0
        # The same for the links (not the scope) against the tissue: all joints up to theirs.
        self._links = self.moving[:-1]
        self._link_reach = np.array([reach[1:, k] for k in self._links])
        self._link_ref_q = np.full((len(self._links), nv), np.nan)
        self._link_ref_d = np.zeros(len(self._links))
        # Height field: the rows' sample fractions along each capsule (fixed lengths).
        self._row_fractions = [
            _fractions(float(np.linalg.norm(c.b - c.a)), _LINK_SPACING_M) for c in caps
        ]
        self._row_fractions[-1] = _fractions(self._scope_length, _SCOPE_SPACING_M)
        # Height field: the scope too is measured only when its bound could be near.
        self._scope_reach = reach[1:, n - 1]
        self._scope_ref_q = np.full(nv, np.nan)
        self._scope_ref_d = 0.0
        if tissue is not None:
            if self.tissue_height_m != 0.0:
                raise KinematicsError("give the tissue as tissue_height_m or as tissue, not both")
            self.set_tissue(tissue)

    @property
    def tissue_is_plane(self) -> bool:
        """Whether the tissue is a plane (exact closed-form distances and coal's half-space)."""
        return isinstance(self.tissue, TissuePlane)

    def set_tissue(self, surface: object) -> None:
        """Measure from another tissue surface from now on (e.g. at each reset of scenario D).

        Args:
            surface: What :func:`~lapctl.kinematics.tissue_surface.tissue_surface`
                accepts: ``None`` or a number (a plane ``z``), a pair of callables
                ``(height, slope)``, or an object with ``height_m(x, y)`` and
                ``gradient(x, y)`` such as a ``CavityShape``.

        Raises:
            KinematicsError: For anything else.
        """
        self.tissue = tissue_surface(surface)
        #: What the rows evaluate: a surface with a ``half_extent_m`` tabulated every 1 mm.
        self._rows_tissue = self.tissue
        self._extent = half_extent(self.tissue)
        if self._extent is not None and not isinstance(self.tissue, TabulatedSurface):
            self._rows_tissue = TabulatedSurface(self.tissue)
        #: The highest the surface comes (a bound for points outside its square; + 1 mm).
        self._top_m = np.inf
        if isinstance(self._rows_tissue, TabulatedSurface):
            self._top_m = self._rows_tissue.top_m + 0.001
        if isinstance(self.tissue, TissuePlane):
            self.tissue_height_m = float(self.tissue.z_m)
            self._tissue = coal.Halfspace(np.array([0.0, 0.0, 1.0]), self.tissue_height_m)
        self._link_ref_q[:] = np.nan  # the distances last measured were to the old surface
        self._scope_ref_q[:] = np.nan

    @property
    def names(self) -> tuple[str, ...]:
        """The capsules' names (:attr:`SerialArm.capsules`)."""
        return tuple(c.name for c in self.arm.capsules)

    def endpoints(self, data: pin.Data, world_T_shaft: pin.SE3) -> tuple[np.ndarray, np.ndarray]:
        """World endpoints ``(A, B)`` (each (n, 3)) of the capsules (``data`` after FK).

        The capsules of :attr:`SerialArm.capsules` join the joints' origins (the
        base's to joint 1's, each link's to the next joint's, the last link's to
        the scope's proximal end) and the scope's tip to its proximal end, so the
        endpoints are those points (one frame placement per joint).
        """
        model = self.arm.model
        tip = world_T_shaft.translation
        tail = tip - self._scope_length * world_T_shaft.rotation[:, 2]
        P = np.empty((len(self._joint_fids) + 3, 3))
        P[0] = self._base
        for k, fid in enumerate(self._joint_fids):
            P[k + 1] = pin.updateFramePlacement(model, data, fid).translation
        P[-2], P[-1] = tail, tip
        return P[self._ia], P[self._ib]

    def _placement(self, data: pin.Data, i: int) -> coal.Transform3s:
        M = data.oMi[int(self.joint_ids[i])] * self._local[i]
        tf = coal.Transform3s()
        tf.setRotation(M.rotation)
        tf.setTranslation(M.translation)
        return tf

    def _pair(self, data: pin.Data, i: int, j: int) -> PairDistance:
        result = coal.DistanceResult()
        d = coal.distance(
            self._shapes[i],
            self._placement(data, i),
            self._shapes[j],
            self._placement(data, j),
            self._request,
            result,
        )
        return PairDistance(
            i, j, float(d), np.array(result.getNearestPoint1()), np.array(result.getNearestPoint2())
        )

    def pair_distance(self, data: pin.Data, i: int, j: int) -> PairDistance:
        """The coal distance and witness points of capsules ``i`` and ``j`` (``data`` after FK)."""
        return self._pair(data, i, j)

    def near_pairs(self, data: pin.Data, q: np.ndarray, within_m: float) -> list[PairDistance]:
        """The checked pairs closer than ``within_m`` at ``q`` (``data`` after FK at ``q``).

        coal measures a pair only when a conservative bound (its distance when
        last measured, less the most its capsules can have moved relative to
        each other since) could be below ``within_m``; the other pairs are
        certainly farther, and are not measured.
        """
        moved = np.abs(q - self._ref_q)
        bound = self._ref_d - np.where(np.isnan(moved), np.inf, moved * self._pair_reach).sum(
            axis=1
        )
        out = []
        for k in np.flatnonzero(bound < within_m):
            pd = self._pair(data, int(self.pairs[k, 0]), int(self.pairs[k, 1]))
            self.pairs_measured += 1
            self._ref_q[k], self._ref_d[k] = q, pd.distance_m
            if pd.distance_m < within_m:
                out.append(pd)
        return out

    def near_tissue(self, data: pin.Data, q: np.ndarray, within_m: float) -> list[TissuePoint]:
        """The links (not the scope) closer than ``within_m`` to the tissue at ``q``.

        A plane: each link's lowest axis end (exact). A height field: the local
        minima of the distance along each link's axis (sampled every 10 mm).
        Measured only where the conservative bound of :meth:`near_pairs` could
        be below ``within_m``.
        """
        moved = np.abs(q - self._link_ref_q)
        bound = self._link_ref_d - np.where(np.isnan(moved), np.inf, moved * self._link_reach).sum(
            axis=1
        )
        rows = np.flatnonzero(bound < within_m)
        if not self.tissue_is_plane:
            return self._near_surface(data, q, None, within_m, rows)
        out = []
        for row in rows:
            k = int(self._links[row])
            M = pin.updateFramePlacement(
                self.arm.model, data, self._joint_fids[self.joint_ids[k] - 1]
            )
            a, b = M.act(self._a[k]), M.act(self._b[k])
            low = a if a[2] <= b[2] else b
            d = float(low[2] - self.radii[k] - self.tissue_height_m)  # exact for a plane
            self._link_ref_q[row], self._link_ref_d[row] = q, d
            if d < within_m:
                out.append(TissuePoint(k, low, d, _UP))
        return out

    def near_surface(
        self, data: pin.Data, q: np.ndarray, world_T_shaft: pin.SE3, within_m: float, links: bool
    ) -> list[TissuePoint]:
        """A height field: the scope's (and the links') points nearer than ``within_m``.

        The local minima of the distance along each capsule's axis (the scope's
        sampled every 4 mm, the links' every 10 mm), all in one evaluation of
        the surface; a capsule is measured only where its conservative bound
        (:meth:`near_pairs`) could be below ``within_m``.
        """
        rows = np.zeros(0, dtype=int)
        if links:
            moved = np.abs(q - self._link_ref_q)
            bound = self._link_ref_d - np.where(
                np.isnan(moved), np.inf, moved * self._link_reach
            ).sum(axis=1)
            rows = np.flatnonzero(bound < within_m)
        return self._near_surface(data, q, world_T_shaft, within_m, rows)

    def _near_surface(
        self,
        data: pin.Data,
        q: np.ndarray,
        world_T_shaft: pin.SE3 | None,
        within_m: float,
        link_rows: np.ndarray,
    ) -> list[TissuePoint]:
        caps: list[int] = []
        axes: list[np.ndarray] = []
        for row in link_rows:
            k = int(self._links[row])
            M = pin.updateFramePlacement(
                self.arm.model, data, self._joint_fids[self.joint_ids[k] - 1]
            )
            a = M.act(self._a[k])
            caps.append(k)
            axes.append(a + self._row_fractions[k] * (M.act(self._b[k]) - a))
        scope = len(self.radii) - 1
        if world_T_shaft is not None:
            moved = np.abs(q - self._scope_ref_q)
            if (
                self._scope_ref_d
                - np.where(np.isnan(moved), np.inf, moved * self._scope_reach).sum()
                < within_m
            ):
                tip = world_T_shaft.translation
                tail = tip - self._scope_length * world_T_shaft.rotation[:, 2]
                caps.append(scope)
                axes.append(tip + self._row_fractions[scope] * (tail - tip))
        if not caps:
            return []
        d, n, lower = self._axis_distances(axes, caps)
        out = []
        start = 0
        for k, pts in zip(caps, axes, strict=True):
            dk = d[start : start + len(pts)]
            low = float(lower[start : start + len(pts)].min())
            if k == scope:
                self._scope_ref_q, self._scope_ref_d = q.copy(), low
            else:
                row = int(np.flatnonzero(self._links == k)[0])
                self._link_ref_q[row], self._link_ref_d[row] = q, low
            left = np.concatenate([[np.inf], dk[:-1]])
            right = np.concatenate([dk[1:], [np.inf]])
            for i in np.flatnonzero((dk <= left) & (dk < right) & (dk < within_m)):
                out.append(TissuePoint(k, pts[i], float(dk[i]), n[start + i]))
            start += len(pts)
        return out

    def _axis_distances(
        self, axes: list[np.ndarray], caps: list[int], exact: bool = False
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Distances (less the radii) of axis points from a height field, normals, lower bounds.

        The lower bounds are finite: outside the surface's square, the distance
        to the box over the square up to the surface's highest sample (+ 1 mm),
        less the radius.
        """
        P = np.concatenate(axes)
        r = np.concatenate(
            [np.full(len(a), self.radii[k]) for a, k in zip(axes, caps, strict=True)]
        )
        e = self._extent
        if exact:
            found = surface_distances(self.tissue, P)
        else:  # the rows: points built here, the surface checked by set_tissue
            found = _distances(self._rows_tissue, P, DEFAULT_REFINE, e)
        d = found.distance_m - r
        lower = d
        if e is not None:
            out = np.sqrt(
                np.maximum(np.abs(P[:, 0]) - e, 0.0) ** 2
                + np.maximum(np.abs(P[:, 1]) - e, 0.0) ** 2
                + np.maximum(P[:, 2] - self._top_m, 0.0) ** 2
            )
            lower = np.where(np.isfinite(d), d, out - r)
        return d, found.normal, lower

    def tissue_distances(self, q: ArrayLike) -> np.ndarray:
        """The distance (m) of every moving capsule (:attr:`moving`) from the tissue.

        A plane: coal's capsule to half-space distance. A height field: the
        least approximate distance (:func:`~lapctl.kinematics.tissue_surface.surface_distances`)
        of points every 1 mm along each capsule's axis, less its radius (``inf``
        for a capsule wholly outside the surface's square). Negative where a
        capsule is inside the tissue.
        """
        arr = self.arm.check_q(q)
        pin.forwardKinematics(self.arm.model, self._data, arr)
        out = np.empty(len(self.moving))
        if not self.tissue_is_plane:
            T = pin.SE3(self.arm.shaft_pose(arr))
            A, B = self.endpoints(self._data, T)
            caps = [int(i) for i in self.moving]
            axes = [_axis_points(A[i], B[i], _REPORT_SPACING_M) for i in caps]
            d = self._axis_distances(axes, caps, exact=True)[0]
            ends = np.cumsum([len(a) for a in axes])
            return np.minimum.reduceat(d, np.concatenate([[0], ends[:-1]]))
        for k, i in enumerate(self.moving):
            result = coal.DistanceResult()
            out[k] = coal.distance(
                self._shapes[i],
                self._placement(self._data, int(i)),
                self._tissue,
                coal.Transform3s(),
                self._request,
                result,
            )
        return out

    def clearances(self, q: ArrayLike) -> ArmClearances:
        """The smallest tissue and self distances at ``q`` (every checked pair, with coal)."""
        tissue = float(self.tissue_distances(q).min())  # leaves self._data at q
        best, pair = np.inf, ("", "")
        for i, j in self.pairs:
            d = self._pair(self._data, int(i), int(j)).distance_m
            if d < best:
                best, pair = d, (self.names[i], self.names[j])
        return ArmClearances(tissue, float(best), pair)
