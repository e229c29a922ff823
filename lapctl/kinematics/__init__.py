"""Kinematics of the arms holding the laparoscope: Pinocchio models, RCM, camera, coal distances.

The lapctl arm (:class:`LaparoscopeArm`, a mechanical RCM), general serial
arms with a software RCM (:func:`make_arm`, :class:`RcmFollower`), 0/30/45
degree scopes, the paper's actions.

Camera intrinsics live in :mod:`lapctl.camera` (re-exported here).

>>> from lapctl.kinematics import LaparoscopeArm
>>> LaparoscopeArm().n_active
4
"""

from lapctl.assets.urdf_builder import SCOPE_ANGLES_DEG
from lapctl.camera import DEFAULT_FOV_Y_DEG, CameraIntrinsics
from lapctl.kinematics.actions import (
    CONTINUOUS_JOINTS,
    CONTINUOUS_JOINTS_ROLL,
    DISCRETE_ACTIONS,
    ROLL_ACTIONS,
    STEP_ANGLE_RAD,
    STEP_INSERTION_M,
    STEP_LIMITS,
    STEP_LIMITS_ROLL,
    STEP_ROLL_RAD,
    JointStep,
    action_delta,
    apply_action,
)
from lapctl.kinematics.arm import (
    ACTIVE_JOINT_NAMES,
    DEFAULT_SETUP,
    SETUP_JOINT_NAMES,
    LaparoscopeArm,
    ScopeArm,
)
from lapctl.kinematics.arm_collision import ArmClearances, ArmCollisionModel, TissuePoint
from lapctl.kinematics.arms import ARM_NAMES, make_arm
from lapctl.kinematics.collision import Clearances, CollisionModel
from lapctl.kinematics.horizon import (
    horizon_error_deg,
    horizon_error_rad,
    horizon_jacobian,
    horizon_reference_up,
)
from lapctl.kinematics.rcm_follower import (
    FollowStep,
    RcmFollower,
    SelfClearance,
    TissueClearance,
)
from lapctl.kinematics.serial_arm import ARM_SPECS, ArmSpec, SerialArm
from lapctl.kinematics.tissue_surface import (
    HeightField,
    SurfaceDistances,
    TabulatedSurface,
    TissuePlane,
    TissueSurface,
    surface_distances,
)
from lapctl.task import HORIZON_BOUND_DEG

__all__ = [
    "LaparoscopeArm",
    "ScopeArm",
    "SerialArm",
    "ArmSpec",
    "ARM_SPECS",
    "ARM_NAMES",
    "SCOPE_ANGLES_DEG",
    "make_arm",
    "RcmFollower",
    "FollowStep",
    "TissueClearance",
    "SelfClearance",
    "ArmCollisionModel",
    "ArmClearances",
    "TissuePoint",
    "TissueSurface",
    "TissuePlane",
    "HeightField",
    "TabulatedSurface",
    "SurfaceDistances",
    "surface_distances",
    "ACTIVE_JOINT_NAMES",
    "SETUP_JOINT_NAMES",
    "DEFAULT_SETUP",
    "DISCRETE_ACTIONS",
    "JointStep",
    "STEP_ANGLE_RAD",
    "STEP_INSERTION_M",
    "STEP_LIMITS",
    "STEP_LIMITS_ROLL",
    "STEP_ROLL_RAD",
    "ROLL_ACTIONS",
    "CONTINUOUS_JOINTS",
    "CONTINUOUS_JOINTS_ROLL",
    "HORIZON_BOUND_DEG",
    "horizon_reference_up",
    "horizon_error_deg",
    "horizon_error_rad",
    "horizon_jacobian",
    "action_delta",
    "apply_action",
    "CollisionModel",
    "Clearances",
    "CameraIntrinsics",
    "DEFAULT_FOV_Y_DEG",
]
