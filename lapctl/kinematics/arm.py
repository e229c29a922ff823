"""The laparoscope arm on Pinocchio: forward kinematics, camera Jacobian, RCM.

:class:`ScopeArm` is what every arm holding a scope offers; :class:`LaparoscopeArm`
is lapctl's eight-joint arm with its mechanical RCM.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from lapctl._validation import as_real_array, is_number
from lapctl.assets.urdf_builder import check_scope_angle, laparoscope_arm_urdf
from lapctl.errors import JointLimitError, KinematicsError

__all__ = ["ScopeArm", "LaparoscopeArm", "SETUP_JOINT_NAMES", "ACTIVE_JOINT_NAMES", "DEFAULT_SETUP"]

SETUP_JOINT_NAMES: tuple[str, ...] = ("joint1", "joint2", "joint3", "joint4")
ACTIVE_JOINT_NAMES: tuple[str, ...] = ("joint5", "joint6", "joint7", "joint8")

#: Default placement of the passive set-up joints: puts the trocar (RCM) at
#: (0, 0, 0.15) m, 15 cm above the tissue plane z = 0.
DEFAULT_SETUP: Mapping[str, float] = {"joint1": 0.30, "joint2": 0.0, "joint3": 0.45, "joint4": 0.0}

#: Home of the active joints: scope vertical, no roll, tip 50 mm past the trocar.
DEFAULT_HOME: tuple[float, ...] = (0.0, 0.0, 0.0, 0.05)

_LIMIT_SLACK = 1e-9


class ScopeArm:
    """What every arm holding a laparoscope offers (a Pinocchio model with a ``camera_optical`` frame).

    Subclasses (:class:`LaparoscopeArm`, :class:`lapctl.kinematics.SerialArm`)
    build ``self.model`` and call :meth:`_finish_init`. The configuration ``q``
    holds the active joints, in the order of :attr:`active_joint_names`.
    """

    camera_frame: str = "camera_optical"
    #: The frame at the scope tip with ``z`` along the shaft (into the patient).
    shaft_frame: str = "scope_link"

    model: pin.Model
    data: pin.Data
    _joint_names: tuple[str, ...]
    _home: np.ndarray
    _rcm: np.ndarray
    _urdf_path: Path
    _scope_angle: int

    def _finish_init(self, path: Path, scope_angle_deg: int) -> None:
        """Frame ids, limits and the model's data, once ``self.model`` is built."""
        self.data = self.model.createData()
        for frame in (self.camera_frame, self.shaft_frame):
            if not self.model.existFrame(frame):
                raise KinematicsError(f"URDF {path} has no link named {frame!r}")
        self._camera_fid = self.model.getFrameId(self.camera_frame)
        self._shaft_fid = self.model.getFrameId(self.shaft_frame)
        self._urdf_path = path
        self._scope_angle = scope_angle_deg
        self._lower = np.array(self.model.lowerPositionLimit, dtype=float)
        self._upper = np.array(self.model.upperPositionLimit, dtype=float)
        self._velocity = np.array(self.model.velocityLimit, dtype=float)

    @property
    def urdf_path(self) -> Path:
        """Path of the URDF this model was built from."""
        return self._urdf_path

    @property
    def active_joint_names(self) -> tuple[str, ...]:
        """Names of the active joints, in the order of ``q``."""
        return self._joint_names

    @property
    def n_active(self) -> int:
        """Number of active joints."""
        return len(self._joint_names)

    @property
    def scope_angle_deg(self) -> int:
        """Angle (degrees) between the scope shaft and the optical axis (0, 30 or 45)."""
        return self._scope_angle

    @property
    def velocity_limits(self) -> np.ndarray:
        """Velocity limits of the active joints (rad/s or m/s, from the URDF), a copy."""
        return self._velocity.copy()

    @property
    def lower(self) -> np.ndarray:
        """Lower limits of the active joints (rad; m for a prismatic joint), a copy."""
        return self._lower.copy()

    @property
    def upper(self) -> np.ndarray:
        """Upper limits of the active joints (rad; m for a prismatic joint), a copy."""
        return self._upper.copy()

    @property
    def rcm_point(self) -> np.ndarray:
        """The trocar point (remote centre of motion) in the world frame (m), a copy."""
        return self._rcm.copy()

    def home(self) -> np.ndarray:
        """Return the home configuration (a new array)."""
        return self._home.copy()

    def check_q(self, q: ArrayLike, name: str = "q") -> np.ndarray:
        """Return ``q`` as a new float vector of length :attr:`n_active`, or raise :class:`KinematicsError`."""
        arr = as_real_array(q, name, KinematicsError, what="a numeric vector")
        if arr.shape != (self.n_active,):
            raise KinematicsError(
                f"{name} must have shape ({self.n_active},) for joints "
                f"{', '.join(self._joint_names)}; got shape {arr.shape}"
            )
        if not np.all(np.isfinite(arr)):
            raise KinematicsError(f"{name} must be finite, got {arr.tolist()}")
        return arr

    def within_limits(self, q: ArrayLike, tol: float = _LIMIT_SLACK) -> bool:
        """Whether ``q`` lies inside the joint limits (with tolerance ``tol``)."""
        arr = self.check_q(q)
        if not (is_number(tol) and np.isfinite(tol) and tol >= 0):
            raise KinematicsError(f"tol must be a finite number >= 0, got {tol!r}")
        return bool(np.all(arr >= self._lower - tol) and np.all(arr <= self._upper + tol))

    def check_within_limits(self, q: ArrayLike, name: str = "q") -> np.ndarray:
        """Return a validated copy of ``q``; raise :class:`JointLimitError` outside the limits."""
        arr = self.check_q(q, name=name)
        bad = (arr < self._lower - _LIMIT_SLACK) | (arr > self._upper + _LIMIT_SLACK)
        if np.any(bad):
            parts = [
                f"{self._joint_names[i]}={arr[i]:.6g} not in [{self._lower[i]:.6g}, "
                f"{self._upper[i]:.6g}]"
                for i in np.flatnonzero(bad)
            ]
            raise JointLimitError(f"{name} outside the joint limits: " + "; ".join(parts))
        return arr

    def clip(self, q: ArrayLike) -> np.ndarray:
        """Return ``q`` clipped to the joint limits."""
        return np.clip(self.check_q(q), self._lower, self._upper)

    def frame_pose(self, q: ArrayLike, frame: str) -> np.ndarray:
        """4×4 ``world_T_frame`` of any frame (link) of the model at ``q``.

        Raises:
            KinematicsError: For a bad ``q`` or an unknown frame name.
        """
        if not isinstance(frame, str) or not self.model.existFrame(frame):
            known = sorted({f.name for f in self.model.frames})
            raise KinematicsError(f"unknown frame {frame!r}; known frames: {', '.join(known)}")
        arr = self.check_q(q)
        fid = self.model.getFrameId(frame)
        pin.forwardKinematics(self.model, self.data, arr)
        return np.array(pin.updateFramePlacement(self.model, self.data, fid).homogeneous)

    def camera_pose(self, q: ArrayLike) -> np.ndarray:
        """4×4 ``world_T_camera`` of ``camera_optical`` (OpenCV optical frame) at ``q``."""
        arr = self.check_q(q)
        pin.forwardKinematics(self.model, self.data, arr)
        return np.array(
            pin.updateFramePlacement(self.model, self.data, self._camera_fid).homogeneous
        )

    def camera_jacobian(self, q: ArrayLike) -> np.ndarray:
        """Camera twist Jacobian, shape (6, n_active), expressed in the camera frame.

        Rows are ``[v; ω]``: the linear velocity of the camera origin and the
        angular velocity, both in ``camera_optical`` coordinates, per unit of
        active joint velocity.
        """
        arr = self.check_q(q)
        return np.array(
            pin.computeFrameJacobian(self.model, self.data, arr, self._camera_fid, pin.LOCAL)
        )

    def camera_pose_and_jacobian(self, q: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """``(camera_pose(q), camera_jacobian(q))`` from one forward pass (hot path)."""
        arr = self.check_q(q)
        pin.computeJointJacobians(self.model, self.data, arr)  # includes forward kinematics
        pose = pin.updateFramePlacement(self.model, self.data, self._camera_fid).homogeneous
        jac = pin.getFrameJacobian(self.model, self.data, self._camera_fid, pin.LOCAL)
        return np.array(pose), np.array(jac)

    def shaft_pose(self, q: ArrayLike) -> np.ndarray:
        """4×4 ``world_T_shaft`` of ``scope_link`` (origin at the tip, ``z`` along the shaft)."""
        arr = self.check_q(q)
        pin.forwardKinematics(self.model, self.data, arr)
        return np.array(
            pin.updateFramePlacement(self.model, self.data, self._shaft_fid).homogeneous
        )

    def rcm_error(self, q: ArrayLike) -> float:
        """Distance (m) of the trocar point from the scope's shaft axis line at ``q``.

        The shaft axis, not the optical axis: they differ for an oblique scope.
        """
        T = self.shaft_pose(q)
        origin, axis = T[:3, 3], T[:3, 2]
        d = self._rcm - origin
        return float(np.linalg.norm(d - np.dot(d, axis) * axis))


class LaparoscopeArm(ScopeArm):
    """Kinematic model of the eight-joint laparoscope arm (Pinocchio).

    The model is built from the packaged URDF; the passive set-up joints 1–4 are
    locked at ``setup_joint_values`` (a Pinocchio reduced model), which leaves the
    active joints 5–8 as the configuration ``q`` (rad, rad, rad, m).

    Args:
        urdf_path: URDF to load; the packaged arm by default.
        setup_joint_values: Values of ``joint1``–``joint4`` (missing keys take
            :data:`DEFAULT_SETUP`).
        home_q: Active-joint home configuration (``DEFAULT_HOME`` by default).
        scope_angle_deg: The scope's angle between shaft and optical axis, one of
            :data:`lapctl.assets.urdf_builder.SCOPE_ANGLES_DEG` (0: the packaged
            URDF; 30 or 45: the same model with ``camera_optical`` turned, a
            generated file). Not with ``urdf_path``.

    Example:
        >>> import numpy as np
        >>> arm = LaparoscopeArm()
        >>> arm.active_joint_names
        ('joint5', 'joint6', 'joint7', 'joint8')
        >>> np.round(arm.rcm_point, 3).tolist()
        [0.0, 0.0, 0.15]
        >>> T = arm.camera_pose(arm.home())
        >>> (np.round(T[:3, 3], 3) + 0.0).tolist(), (np.round(T[:3, 2], 3) + 0.0).tolist()
        ([0.0, 0.0, 0.1], [0.0, 0.0, -1.0])
        >>> arm.rcm_error(arm.home()) < 1e-12
        True
    """

    def __init__(
        self,
        urdf_path: str | Path | None = None,
        setup_joint_values: Mapping[str, float] | None = None,
        home_q: ArrayLike | None = None,
        scope_angle_deg: int = 0,
    ) -> None:
        if urdf_path is not None and not isinstance(urdf_path, (str, Path)):
            raise KinematicsError(f"urdf_path must be a path, got {urdf_path!r}")
        angle = check_scope_angle(scope_angle_deg)
        if urdf_path is not None and angle != 0:
            raise KinematicsError("give urdf_path or scope_angle_deg, not both")
        path = Path(urdf_path) if urdf_path is not None else laparoscope_arm_urdf(angle)
        if not path.is_file():
            raise KinematicsError(f"URDF file not found: {path}")
        try:
            full = pin.buildModelFromUrdf(str(path))
        except (RuntimeError, ValueError) as exc:
            raise KinematicsError(f"Pinocchio could not load {path}: {exc}") from exc
        setup = dict(DEFAULT_SETUP)
        if setup_joint_values is not None:
            unknown = set(setup_joint_values) - set(SETUP_JOINT_NAMES)
            if unknown:
                raise KinematicsError(
                    f"unknown set-up joints {sorted(unknown)}; allowed: {list(SETUP_JOINT_NAMES)}"
                )
            for k, v in setup_joint_values.items():
                if not is_number(v):
                    raise KinematicsError(f"set-up joint {k!r} must be a number, got {v!r}")
                setup[k] = float(v)
        q_full = pin.neutral(full)
        lock_ids = []
        for name in SETUP_JOINT_NAMES:
            if not full.existJointName(name):
                raise KinematicsError(f"URDF {path} has no joint named {name!r}")
            jid = full.getJointId(name)
            idx = full.joints[jid].idx_q
            lo, hi = full.lowerPositionLimit[idx], full.upperPositionLimit[idx]
            value = setup[name]
            if not (np.isfinite(value) and lo - _LIMIT_SLACK <= value <= hi + _LIMIT_SLACK):
                raise JointLimitError(f"set-up value {name}={value} outside [{lo}, {hi}]")
            q_full[idx] = value
            lock_ids.append(jid)
        self.model = pin.buildReducedModel(full, lock_ids, q_full)
        names = tuple(self.model.names[1:])
        if names != ACTIVE_JOINT_NAMES:
            raise KinematicsError(
                f"expected active joints {ACTIVE_JOINT_NAMES}, URDF gives {names}"
            )
        self._joint_names = ACTIVE_JOINT_NAMES
        self._finish_init(path, angle)
        self._setup = {k: setup[k] for k in SETUP_JOINT_NAMES}
        try:
            home = np.asarray(DEFAULT_HOME if home_q is None else home_q, dtype=float)
        except (TypeError, ValueError) as exc:
            raise KinematicsError(
                f"home_q must be {len(DEFAULT_HOME)} numbers, got {home_q!r}"
            ) from exc
        self._home = self.check_within_limits(home, name="home_q")
        # The RCM is where the joint5 and joint6 axes meet: joint5's origin, whose
        # placement does not depend on the active joints.
        pin.forwardKinematics(self.model, self.data, self._home)
        self._rcm = np.array(self.data.oMi[self.model.getJointId("joint5")].translation)

    @property
    def setup_joint_values(self) -> dict[str, float]:
        """Values of the locked set-up joints 1–4 (a copy)."""
        return dict(self._setup)

    def __repr__(self) -> str:
        angle = f", scope_angle_deg={self._scope_angle}" if self._scope_angle else ""
        return f"LaparoscopeArm(urdf_path={str(self._urdf_path)!r}, setup={self._setup}{angle})"
