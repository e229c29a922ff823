"""Kinematics of the laparoscope arm: Pinocchio model, RCM, camera pose, actions, coal distances.

Camera intrinsics live in :mod:`lapctl.camera` (re-exported here).

>>> from lapctl.kinematics import LaparoscopeArm
>>> LaparoscopeArm().n_active
4
"""

from lapctl.camera import DEFAULT_FOV_Y_DEG, CameraIntrinsics
from lapctl.kinematics.actions import (
    DISCRETE_ACTIONS,
    STEP_ANGLE_RAD,
    STEP_INSERTION_M,
    STEP_LIMITS,
    JointStep,
    action_delta,
    apply_action,
)
from lapctl.kinematics.arm import (
    ACTIVE_JOINT_NAMES,
    DEFAULT_SETUP,
    SETUP_JOINT_NAMES,
    LaparoscopeArm,
)
from lapctl.kinematics.collision import Clearances, CollisionModel

__all__ = [
    "LaparoscopeArm",
    "ACTIVE_JOINT_NAMES",
    "SETUP_JOINT_NAMES",
    "DEFAULT_SETUP",
    "DISCRETE_ACTIONS",
    "JointStep",
    "STEP_ANGLE_RAD",
    "STEP_INSERTION_M",
    "STEP_LIMITS",
    "action_delta",
    "apply_action",
    "CollisionModel",
    "Clearances",
    "CameraIntrinsics",
    "DEFAULT_FOV_Y_DEG",
]
