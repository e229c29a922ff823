"""The one exception tree of lapctl.

Every error that lapctl raises on purpose is a :class:`LapctlError`, so a caller
can catch the whole library with one ``except`` clause, and a subclass says which
part of the library refused the input:

>>> from lapctl.errors import LapctlError, ConfigurationError
>>> issubclass(ConfigurationError, LapctlError)
True
"""

from __future__ import annotations

__all__ = [
    "LapctlError",
    "ConfigurationError",
    "KinematicsError",
    "JointLimitError",
    "VisionError",
    "CheckpointError",
    "SimulationError",
    "ActionError",
    "SolverError",
    "MissingDependencyError",
    "OutputError",
    "BagError",
    "BagTopicError",
    "BagMessageTypeError",
    "ImageEncodingError",
    "DriverError",
    "LapctlWarning",
]


class LapctlError(Exception):
    """Base class of every error lapctl raises deliberately."""


class ConfigurationError(LapctlError, ValueError):
    """An argument, option or configuration value is invalid."""


class KinematicsError(LapctlError, ValueError):
    """A joint vector, frame name or geometric query is invalid."""


class JointLimitError(KinematicsError):
    """A joint vector lies outside the joint limits where it must lie inside."""


class VisionError(LapctlError, ValueError):
    """A frame or weight map is not what the vision pipeline accepts."""


class CheckpointError(LapctlError):
    """A model checkpoint is missing, corrupt, unsafe or of another architecture."""


class SimulationError(LapctlError):
    """The simulator failed (PyBullet error, closed environment, ...)."""


class ActionError(LapctlError, ValueError):
    """An action lies outside the environment's or policy's action space."""


class SolverError(LapctlError):
    """A QP solver is unknown, missing, or failed to return a solution."""


class MissingDependencyError(LapctlError, ImportError):
    """An optional dependency is missing; the message names the extra to install.

    Args:
        package: The import name that failed.
        extra: The ``pip install 'lapctl[extra]'`` extra that provides it.
    """

    def __init__(self, package: str, extra: str) -> None:
        super().__init__(
            f"the optional dependency {package!r} is not installed; "
            f"install it with: pip install 'lapctl[{extra}]'"
        )
        self.package = package
        self.extra = extra


class OutputError(LapctlError):
    """A command's records could not be written (no permission, a full disk, ...).

    The message names the path and the cause, and what was kept to resume from.
    """


class BagError(LapctlError):
    """A ROS 2 bag or MCAP file is missing, corrupt, or cannot be written."""


class BagTopicError(BagError, ConfigurationError):
    """A bag has no topic of the name (or no image topic) that was asked for."""


class BagMessageTypeError(BagError, ConfigurationError):
    """A bag topic carries another message type than the one asked for."""


class ImageEncodingError(BagError):
    """An image message is in an encoding (or compressed format) lapctl cannot decode."""


class DriverError(LapctlError):
    """A robot arm's driver refused a command or failed (:mod:`lapctl.runtime.drivers`)."""


class LapctlWarning(UserWarning):
    """Base class of the warnings lapctl issues: the input was used, but look at it."""
