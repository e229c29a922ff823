"""``make_arm``: the arms that hold lapctl's laparoscope, by name.

>>> from lapctl.kinematics import make_arm
>>> make_arm("panda", scope_angle_deg=30)
SerialArm('panda', scope_angle_deg=30)
>>> make_arm("lapctl-8").n_active
4
"""

from __future__ import annotations

from lapctl.assets.urdf_builder import check_scope_angle
from lapctl.errors import ConfigurationError
from lapctl.kinematics.arm import LaparoscopeArm, ScopeArm
from lapctl.kinematics.serial_arm import ARM_SPECS, SerialArm

__all__ = ["ARM_NAMES", "make_arm"]

#: The arms :func:`make_arm` builds: lapctl's own (mechanical RCM) and two serial arms.
ARM_NAMES: tuple[str, ...] = ("lapctl-8", *ARM_SPECS)


def make_arm(name: str = "lapctl-8", scope_angle_deg: int = 0) -> ScopeArm:
    """The arm ``name`` holding a ``scope_angle_deg`` laparoscope.

    Args:
        name: ``"lapctl-8"`` (:class:`LaparoscopeArm`, the RCM held by its
            mechanism), ``"lbr-iiwa"`` or ``"panda"`` (:class:`SerialArm`, the RCM
            held in software by :class:`~lapctl.kinematics.RcmFollower`).
        scope_angle_deg: 0, 30 or 45.

    Raises:
        ConfigurationError: For an unknown arm or scope angle.
    """
    if not isinstance(name, str) or name not in ARM_NAMES:
        raise ConfigurationError(f"unknown arm {name!r}; allowed: {', '.join(ARM_NAMES)}")
    angle = check_scope_angle(scope_angle_deg)
    if name == "lapctl-8":
        return LaparoscopeArm(scope_angle_deg=angle)
    return SerialArm(ARM_SPECS[name], scope_angle_deg=angle)
