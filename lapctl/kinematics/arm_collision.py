"""Capsule distances of a serial arm holding a scope (coal): self-collision and the tissue.

Each link of a :class:`~lapctl.kinematics.SerialArm` is a capsule from its
joint's origin to the next joint's origin (:attr:`SerialArm.capsules`), the
scope a thin capsule along its shaft. :class:`ArmCollisionModel` measures
with coal the distance of every capsule from the tissue half-space and of
every pair of capsules that are not neighbours in the chain (three links
apart or more, and apart at home), and gives the witness points that
:class:`~lapctl.kinematics.RcmFollower` linearises. The base's capsule does
not move and stands beside the patient: it is left out of the tissue distances.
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

__all__ = ["ArmClearances", "ArmCollisionModel", "PairDistance"]

#: Capsules at most this far apart in the chain are neighbours (never checked).
_NEIGHBOURS = 2


class ArmClearances(NamedTuple):
    """Smallest distances (m) at one configuration: from the tissue, and between link pairs."""

    tissue_m: float
    self_m: float
    closest_pair: tuple[str, str]


class PairDistance(NamedTuple):
    """The distance of two capsules and their witness points (world, m)."""

    i: int
    j: int
    distance_m: float
    point_i: np.ndarray
    point_j: np.ndarray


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
    """coal capsules of a serial arm and its scope, the tissue plane, and the pairs to check.

    Args:
        arm: The arm.
        tissue_height_m: The tissue plane ``z = tissue_height_m``.
        min_home_gap_m: Pairs of capsules closer than this at the arm's home are
            not checked (they touch by construction: a joint's housing).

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
        self, arm: SerialArm, tissue_height_m: float = 0.0, min_home_gap_m: float = 0.02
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

    def near_tissue(
        self, data: pin.Data, q: np.ndarray, within_m: float
    ) -> list[tuple[int, np.ndarray, float]]:
        """The links (not the scope) closer than ``within_m`` to the tissue at ``q``.

        Each as ``(capsule, lowest point (world), distance)``; measured only where
        the conservative bound of :meth:`near_pairs` could be below ``within_m``.
        """
        moved = np.abs(q - self._link_ref_q)
        bound = self._link_ref_d - np.where(np.isnan(moved), np.inf, moved * self._link_reach).sum(
            axis=1
        )
        out = []
        for row in np.flatnonzero(bound < within_m):
            k = int(self._links[row])
            M = pin.updateFramePlacement(
                self.arm.model, data, self._joint_fids[self.joint_ids[k] - 1]
            )
            a, b = M.act(self._a[k]), M.act(self._b[k])
            low = a if a[2] <= b[2] else b
            d = float(low[2] - self.radii[k] - self.tissue_height_m)  # exact for a plane
            self._link_ref_q[row], self._link_ref_d[row] = q, d
            if d < within_m:
                out.append((k, low, d))
        return out

    def tissue_distances(self, q: ArrayLike) -> np.ndarray:
        """The coal distance (m) of every moving capsule (:attr:`moving`) from the tissue half-space.

        Negative where a capsule is inside the tissue.
        """
        arr = self.arm.check_q(q)
        pin.forwardKinematics(self.arm.model, self._data, arr)
        out = np.empty(len(self.moving))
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
