"""General serial arms holding a laparoscope at the flange, with the RCM kept in software.

A :class:`SerialArm` is a 7-joint arm from ``pybullet_data`` (the KUKA LBR iiwa 7
R800, the Franka Panda) with a laparoscope fixed to its flange, loaded by
Pinocchio from one generated URDF (:func:`lapctl.assets.urdf_builder.serial_arm_urdf`)
that PyBullet loads too. Its base is placed (:class:`ArmSpec`) so that the arm
can hold the scope through lapctl's trocar; the home configuration is found
at construction by a damped least-squares IK from a fixed seed (deterministic)
and checked.

The scope's motion about the trocar is described by the four *scope
coordinates* ``s = (pan, tilt, roll, insertion)``, defined as the active
chain of the lapctl arm (``joint5``–``joint8`` of :class:`LaparoscopeArm`,
about the same RCM point): on every arm, scope coordinates ``s`` mean the
scope pose :meth:`SerialArm.scope_pose` ``(s)`` = ``LaparoscopeArm.shaft_pose(s)``.
:class:`lapctl.kinematics.RcmFollower` moves the arm's joints to follow them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from lapctl.assets.urdf_builder import (
    SCOPE_LENGTH_M,
    SCOPE_RADIUS_M,
    check_scope_angle,
    serial_arm_urdf,
)
from lapctl.errors import KinematicsError
from lapctl.kinematics.arm import LaparoscopeArm, ScopeArm

__all__ = ["ArmSpec", "Capsule", "SerialArm", "ARM_SPECS"]

#: The scope's holder: the shaft's proximal end lies this far from the flange.
HOLDER_LENGTH_M = 0.05

#: Margin (rad) the home configuration keeps from every joint limit.
HOME_LIMIT_MARGIN_RAD = 0.1


@dataclass(frozen=True)
class ArmSpec:
    """How a serial arm from ``pybullet_data`` is set up to hold the scope.

    Attributes:
        name: The arm's name in :func:`lapctl.kinematics.make_arm`.
        source: The URDF, relative to ``pybullet_data.getDataPath()``.
        flange_link: The link the scope is fixed to.
        base_xyz: Where the arm's base sits in lapctl's world (m).
        base_rpy: The base's orientation (rad).
        seed_q: The IK's start for the home configuration.
        capsule_radius_m: Radius of the capsules around the links (self-collision
            and tissue distances).
        flange_offset_m: Distance from the flange link's frame to the flange face
            along its ``z`` axis.
        mount_yaw_rad: The tool's turn about the flange axis (keeps the last joint
            near the middle of its range at home).
        drop_links: Links removed from the source (the gripper).
        velocity_limits: Joint velocity limits (rad/s) that replace the source's.
    """

    name: str
    source: str
    flange_link: str
    base_xyz: tuple[float, float, float]
    base_rpy: tuple[float, float, float]
    seed_q: tuple[float, ...]
    capsule_radius_m: float
    flange_offset_m: float = 0.0
    mount_yaw_rad: float = 0.0
    drop_links: tuple[str, ...] = ()
    velocity_limits: dict[str, float] = field(default_factory=dict)


#: The arms :func:`lapctl.kinematics.make_arm` builds besides ``lapctl-8``. The
#: iiwa's velocity limits are KUKA's data sheet values for the LBR iiwa 7 R800
#: (98, 98, 100, 130, 140, 180, 180 deg/s; ``pybullet_data`` has 10 rad/s);
#: the Panda's are its URDF's (Franka's data sheet).
ARM_SPECS: dict[str, ArmSpec] = {
    "lbr-iiwa": ArmSpec(
        name="lbr-iiwa",
        source="kuka_iiwa/model.urdf",
        flange_link="lbr_iiwa_link_7",
        base_xyz=(-0.55, 0.0, 0.0),
        base_rpy=(0.0, 0.0, 0.0),
        seed_q=(0.0, 0.6, 0.0, -1.2, 0.0, 1.0, 0.0),
        capsule_radius_m=0.065,
        flange_offset_m=0.045,
        mount_yaw_rad=float(np.pi),
        velocity_limits={
            f"lbr_iiwa_joint_{i + 1}": float(np.deg2rad(v))
            for i, v in enumerate((98, 98, 100, 130, 140, 180, 180))
        },
    ),
    "panda": ArmSpec(
        name="panda",
        source="franka_panda/panda.urdf",
        flange_link="panda_link8",
        base_xyz=(-0.55, 0.0, 0.0),
        base_rpy=(0.0, 0.0, 0.0),
        seed_q=(0.0, 0.3, 0.0, -1.8, 0.0, 2.0, 0.8),
        capsule_radius_m=0.06,
        drop_links=("panda_hand", "panda_leftfinger", "panda_rightfinger", "panda_grasptarget"),
    ),
}


class Capsule(NamedTuple):
    """A segment ``a``–``b`` (m, in the frame of joint ``joint_id``) swept by a sphere of ``radius_m``."""

    name: str
    joint_id: int
    a: np.ndarray
    b: np.ndarray
    radius_m: float


def _solve_home(
    model: pin.Model, fid: int, target: pin.SE3, seed: np.ndarray, iterations: int = 300
) -> tuple[np.ndarray, float]:
    """Damped least-squares IK of frame ``fid`` to ``target`` from ``seed``, within the limits.

    The redundant motion (the null space of the frame's Jacobian) pulls back
    towards ``seed``, so the home keeps the seed's elbow and stays away from the limits.
    """
    data = model.createData()
    lo = model.lowerPositionLimit + HOME_LIMIT_MARGIN_RAD
    hi = model.upperPositionLimit - HOME_LIMIT_MARGIN_RAD
    q = np.clip(seed, lo, hi)
    err = np.inf
    for _ in range(iterations):
        pin.forwardKinematics(model, data, q)
        e = pin.log6(pin.updateFramePlacement(model, data, fid).actInv(target)).vector
        err = float(np.linalg.norm(e))
        if err < 1e-13:
            break
        J = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL)
        J_pinv = J.T @ np.linalg.inv(J @ J.T + 1e-10 * np.eye(6))
        dq = J_pinv @ e + 0.5 * (np.eye(model.nv) - J_pinv @ J) @ (seed - q)
        q = np.clip(q + dq, lo, hi)
    return q, err


class SerialArm(ScopeArm):
    """A 7-joint serial arm holding a laparoscope at its flange (the RCM kept in software).

    Offers what :class:`LaparoscopeArm` offers (limits, home, camera pose and
    Jacobian, RCM point and error), for the arm's own joints; the RCM holds only
    as well as the controller keeps it (:class:`lapctl.kinematics.RcmFollower`).

    Args:
        spec: The arm (:data:`ARM_SPECS`).
        scope_angle_deg: The scope's angle (0, 30 or 45 degrees).

    Raises:
        KinematicsError: When the arm cannot reach the scope's home through the
            trocar within its limits (a bad :class:`ArmSpec`).
    """

    def __init__(self, spec: ArmSpec, scope_angle_deg: int = 0) -> None:
        import pybullet_data

        if not isinstance(spec, ArmSpec):
            raise KinematicsError(f"spec must be an ArmSpec, got {spec!r}")
        angle = check_scope_angle(scope_angle_deg)
        data_root = Path(pybullet_data.getDataPath())
        source = data_root / spec.source
        path = serial_arm_urdf(
            source,
            name=spec.name,
            base_xyz=spec.base_xyz,
            base_rpy=spec.base_rpy,
            flange_link=spec.flange_link,
            mount_xyz=(0.0, 0.0, spec.flange_offset_m + HOLDER_LENGTH_M + SCOPE_LENGTH_M),
            mount_yaw_rad=spec.mount_yaw_rad,
            scope_angle_deg=angle,
            drop_links=spec.drop_links,
            velocity_limits=spec.velocity_limits,
            mesh_root=source.parent,
        )
        try:
            self.model = pin.buildModelFromUrdf(str(path))
        except (RuntimeError, ValueError) as exc:
            raise KinematicsError(f"Pinocchio could not load {path}: {exc}") from exc
        self._joint_names = tuple(self.model.names[1:])
        self._finish_init(path, angle)
        self.spec = spec
        #: The lapctl arm with the same scope: the definition of the scope coordinates.
        self.scope_reference = LaparoscopeArm(scope_angle_deg=angle)
        self._rcm = self.scope_reference.rcm_point
        target = pin.SE3(self.scope_reference.shaft_pose(self.scope_reference.home()))
        seed = np.array(spec.seed_q, dtype=float)
        if seed.shape != (self.model.nq,):
            raise KinematicsError(f"seed_q of {spec.name} must have {self.model.nq} values")
        home, err = _solve_home(self.model, self._shaft_fid, target, seed)
        if err > 1e-9:
            raise KinematicsError(
                f"{spec.name} cannot hold the scope at its home through the trocar "
                f"(IK error {err:.3g}); move its base"
            )
        self._home = self.check_within_limits(home, name="home")
        self._capsules = self._build_capsules()

    def _build_capsules(self) -> tuple[Capsule, ...]:
        """Capsules along the links (joint origin to the next joint origin) and the scope."""
        m = self.model
        r = self.spec.capsule_radius_m
        out = []
        tip = m.frames[self._shaft_fid].placement
        tail = tip.translation - SCOPE_LENGTH_M * tip.rotation[:, 2]
        base = m.frames[m.getFrameId("world_to_base")].placement.translation
        base_to_j1 = m.jointPlacements[1].translation
        out.append(Capsule("base", 0, base.copy(), base_to_j1.copy(), r + 0.01))
        for j in range(1, m.njoints):
            if j + 1 < m.njoints:
                b = m.jointPlacements[j + 1].translation.copy()
            else:  # the last link reaches to the scope's proximal end
                b = tail
            out.append(Capsule(m.names[j], j, np.zeros(3), b, r))
        out.append(Capsule("scope", m.njoints - 1, tip.translation.copy(), tail, SCOPE_RADIUS_M))
        return tuple(out)

    @property
    def name(self) -> str:
        """The arm's name (as :func:`lapctl.kinematics.make_arm` takes it)."""
        return self.spec.name

    @property
    def capsules(self) -> tuple[Capsule, ...]:
        """The collision capsules: the base, one per link, and the scope (last)."""
        return self._capsules

    def scope_home(self) -> np.ndarray:
        """The scope coordinates of :meth:`home` (those of ``LaparoscopeArm.home()``)."""
        return self.scope_reference.home()

    def check_scope_coordinates(self, s: ArrayLike, name: str = "scope coordinates") -> np.ndarray:
        """``s`` (pan, tilt, roll, insertion) as a new vector within the lapctl arm's limits.

        Raises:
            KinematicsError: For a bad shape or value; JointLimitError outside the limits.
        """
        return self.scope_reference.check_within_limits(s, name=name)

    def scope_pose(self, s: ArrayLike) -> np.ndarray:
        """4×4 ``world_T_shaft`` that the scope coordinates ``s`` ask for."""
        return self.scope_reference.shaft_pose(self.check_scope_coordinates(s))

    def __repr__(self) -> str:
        return f"SerialArm({self.spec.name!r}, scope_angle_deg={self._scope_angle})"
