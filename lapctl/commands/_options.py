"""The options several commands share: their flags and their checks (internal).

Every check names the flag the user typed and runs before a command writes anything.
"""

from __future__ import annotations

import json
import math
import os
import shlex
import sys
from pathlib import Path
from typing import Any

from lapctl.errors import ConfigurationError

__all__ = [
    "names",
    "command_line",
    "check_named",
    "check_at_least",
    "check_in",
    "check_positive",
    "check_image_size",
    "check_model_file",
    "check_writable",
]


def names(value: str) -> list[str]:
    """``"a,b c"`` as ``["a", "b", "c"]`` (a list flag's value)."""
    return [v for v in value.replace(",", " ").split() if v]


def command_line(args: Any) -> str:
    """The command line that ran, as the records store it."""
    argv = getattr(args, "argv", None)
    if argv is not None:  # from lapctl.cli.main
        return "lapctl " + shlex.join(argv)
    if sys.argv[0].endswith("lapctl"):
        return "lapctl " + shlex.join(sys.argv[1:])
    return shlex.join(sys.argv)


def check_named(value: Any, flag: str, what: str = "a folder") -> str:
    """``value``, unless it is empty or blank."""
    if value is None or not str(value).strip():
        raise ConfigurationError(f"{flag} must name {what}, got {json.dumps(value or '')}")
    return str(value)


def check_at_least(value: Any, flag: str, low: int = 1) -> None:
    """Refuse a ``value`` below ``low`` (``None`` passes: the flag was not given)."""
    if value is not None and value < low:
        raise ConfigurationError(f"{flag} must be >= {low}, got {value}")


def check_in(value: int, flag: str, low: int, high: int, what: str = "") -> int:
    """``value`` if ``low <= value <= high``; ``what`` says what it counts."""
    if not low <= value <= high:
        raise ConfigurationError(
            f"{flag} must be in [{low}, {high}]{f' ({what})' if what else ''}, got {value}"
        )
    return value


def check_positive(value: float, flag: str) -> float:
    """``value`` as a float, if finite and > 0."""
    if not (math.isfinite(value) and value > 0):
        raise ConfigurationError(f"{flag} must be a number > 0, got {value!r}")
    return float(value)


def check_image_size(size: int, flag: str = "--image-size") -> int:
    """``size`` if the envs render frames of it (:class:`~lapctl.camera.CameraIntrinsics`' rule)."""
    from lapctl.camera import CameraIntrinsics

    try:
        CameraIntrinsics(size, size)
    except ConfigurationError as exc:
        raise ConfigurationError(f"{flag}: {exc}") from None
    return size


def check_model_file(path: str | os.PathLike[str], what: str) -> None:
    """Refuse a model ``path`` that is a folder or missing; ``what`` names it in the message."""
    if not Path(path).is_file():
        why = "is a folder, not a model file" if Path(path).is_dir() else "does not exist"
        raise ConfigurationError(f"{what} {why}")


def check_writable(path: Path, flag: str) -> Path:
    """``path``, if it can be made: its nearest existing folder is a writable folder.

    Nothing is made here (the command makes the missing folders when it writes).
    """
    probe = path
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir():
        raise ConfigurationError(f"{flag} {path}: {probe} is a file, not a folder")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise ConfigurationError(f"{flag} {path} is not writable")
    return path
