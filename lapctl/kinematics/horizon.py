r"""The level horizon: how far the image's up direction has turned from the patient's.

Surgeons expect "up" in the laparoscope image to stay the patient's up. The
*reference up direction* :math:`d` (world) is the image's up at the home pose
of the scope model (:func:`horizon_reference_up`): the patient's cranial
direction as the surgeon sees it at the start of an episode. The *horizon
error* is the signed angle, in the image plane, from the image's up vector
(:math:`-y` of the OpenCV optical frame) to the projection of :math:`d` onto
the image plane. With :math:`a = R^\top d` (``R`` the camera's rotation,
world from camera),

.. math::

    h = \operatorname{atan2}(a_x,\ -a_y),

positive when the reference up appears turned towards the image's right
(clockwise on the screen), in :math:`(-180°, 180°]`. It is 0 at the home pose
by construction, and ``NaN`` where :math:`d` lies along the optical axis
(no projection).

Its derivative with respect to the camera's angular velocity :math:`\omega`
(camera frame; :math:`d` is fixed in the world, so :math:`\dot a = a \times \omega`) is

.. math::

    \dot h = -\omega_z + a_z \frac{a_x \omega_x + a_y \omega_y}{a_x^2 + a_y^2},

which :func:`horizon_jacobian` multiplies into the camera Jacobian's angular
rows (the IBVS-QP's :class:`~lapctl.policies.ibvs.limits.HorizonLimit`).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from lapctl._validation import as_real_array
from lapctl.errors import KinematicsError
from lapctl.kinematics.arm import ScopeArm
from lapctl.kinematics.collision import _check_pose

__all__ = [
    "horizon_reference_up",
    "horizon_error_deg",
    "horizon_error_rad",
    "horizon_jacobian",
]


#: Below this squared length of the projected reference (unit vector), the horizon is undefined.
_DEGENERATE = 1e-12


def horizon_reference_up(arm: ScopeArm) -> np.ndarray:
    """The reference up direction (world, unit): the image's up (−y) at ``arm.home()``.

    Example:
        >>> from lapctl.kinematics import LaparoscopeArm
        >>> (horizon_reference_up(LaparoscopeArm()).round(6) + 0.0).tolist()
        [0.0, 1.0, 0.0]
    """
    if not isinstance(arm, ScopeArm):
        raise KinematicsError(f"arm must be a ScopeArm, got {arm!r}")
    return -arm.camera_pose(arm.home())[:3, 1]


def _reference_in_camera(world_T_camera: ArrayLike, reference_up: ArrayLike) -> np.ndarray:
    T = _check_pose(world_T_camera, "world_T_camera")
    d = as_real_array(reference_up, "reference_up", KinematicsError)
    if d.shape != (3,) or not np.all(np.isfinite(d)) or not np.linalg.norm(d) > 0:
        raise KinematicsError(f"reference_up must be a finite non-zero 3-vector, got {d!r}")
    return T[:3, :3].T @ (d / np.linalg.norm(d))


def horizon_error_rad(world_T_camera: ArrayLike, reference_up: ArrayLike) -> float:
    """The signed horizon error (rad) of camera pose ``world_T_camera`` (see the module docstring)."""
    a = _reference_in_camera(world_T_camera, reference_up)
    if a[0] * a[0] + a[1] * a[1] < _DEGENERATE:
        return float("nan")
    return math.atan2(a[0], -a[1])


def horizon_error_deg(world_T_camera: ArrayLike, reference_up: ArrayLike) -> float:
    """The signed horizon error (degrees) of camera pose ``world_T_camera``.

    Example:
        >>> import numpy as np
        >>> T = np.eye(4)                   # looking along world z, image up = world -y
        >>> horizon_error_deg(T, [0.0, -1.0, 0.0])
        0.0
        >>> round(horizon_error_deg(T, [1.0, -1.0, 0.0]), 6)   # up seen 45 deg to the right
        45.0
    """
    return math.degrees(horizon_error_rad(world_T_camera, reference_up))


def horizon_jacobian(
    world_T_camera: ArrayLike, camera_jacobian: ArrayLike, reference_up: ArrayLike
) -> np.ndarray:
    """``d h / d q`` (rad per joint unit), shape (n,), from the (6, n) camera Jacobian (camera frame, ``[v; ω]``).

    Zeros where the horizon is undefined.
    """
    a = _reference_in_camera(world_T_camera, reference_up)
    J = as_real_array(camera_jacobian, "camera_jacobian", KinematicsError)
    if J.ndim != 2 or J.shape[0] != 6 or not np.all(np.isfinite(J)):
        raise KinematicsError(
            f"camera_jacobian must be a finite (6, n) matrix (rows [v; w]), got shape {J.shape}"
        )
    n2 = a[0] * a[0] + a[1] * a[1]
    if n2 < _DEGENERATE:
        return np.zeros(J.shape[1])
    w = np.array([a[2] * a[0] / n2, a[2] * a[1] / n2, -1.0])
    return np.asarray(w @ J[3:6])
