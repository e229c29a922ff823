"""The ``--record`` and ``--rerun`` flags of the commands: where they write, and the writers (internal).

Every check runs before a command writes anything; nothing is made before
:func:`open_writers`.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

from lapctl.commands._options import check_named
from lapctl.errors import ConfigurationError

if TYPE_CHECKING:  # pragma: no cover
    from lapctl.runtime.bag import ImageFormat

__all__ = [
    "check_bag_folder",
    "check_bag_target",
    "check_rrd_target",
    "require_ros",
    "require_rerun",
    "bag_name",
    "open_writers",
]


def _writable_parent(path: Path, flag: str, value: str) -> None:
    """Refuse ``path`` unless its nearest existing ancestor is a folder this process can write to."""
    probe = path.parent
    while not os.path.lexists(probe):
        probe = probe.parent
    if not probe.is_dir():
        raise ConfigurationError(f"{flag} {value!r}: {str(probe)!r} is a file, not a folder")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise ConfigurationError(f"cannot write to {flag} {value!r}: {str(probe)!r} is read-only")


def check_bag_folder(value: str, flag: str = "--record") -> Path:
    """The folder that will hold one bag per recorded episode (``bench --record DIR``), absolute.

    Raises:
        ConfigurationError: An empty name, a file, a bag, or a folder that cannot
            be written to or made.
    """
    from lapctl.runtime.bag import is_bag

    text = check_named(value, flag, "a folder")
    path = Path(text).absolute()
    if os.path.lexists(path):
        if not path.is_dir():
            raise ConfigurationError(f"{flag} {text!r} is a file, not a folder")
        if is_bag(path):
            raise ConfigurationError(
                f"{flag} {text!r} is a bag; name the folder that is to hold one bag per "
                "recorded episode"
            )
        if not os.access(path, os.W_OK | os.X_OK):
            raise ConfigurationError(f"cannot write to {flag} {text!r}: it is read-only")
    else:
        _writable_parent(path, flag, text)
    return path


def check_bag_target(value: str, flag: str = "--record") -> Path:
    """The bag folder one episode is written to (``render --record BAG``): new, or a bag.

    Raises:
        ConfigurationError: An empty name, something there that is not a bag, or a
            missing or read-only parent folder.
    """
    from lapctl.runtime.bag import is_bag

    text = check_named(value, flag, "a bag folder")
    path = Path(text)
    if os.path.lexists(path) and not is_bag(path):
        raise ConfigurationError(
            f"{flag} {text!r} exists and is not a bag; name a new folder (a bag there is replaced)"
        )
    _check_parent(path, flag, text)
    return path


def check_rrd_target(value: str, flag: str = "--rerun") -> Path:
    """The Rerun recording to write: a ``.rrd`` file (an existing one is replaced)."""
    text = check_named(value, flag, "a .rrd file")
    path = Path(text)
    if path.suffix.lower() != ".rrd":
        raise ConfigurationError(f"{flag} must end in .rrd, got {path.name!r}")
    if path.is_dir():
        raise ConfigurationError(f"{flag} {text!r} is a folder")
    _check_parent(path, flag, text)
    return path


def _check_parent(path: Path, flag: str, value: str) -> None:
    parent = path.parent
    if not parent.is_dir():
        raise ConfigurationError(f"{flag} {value!r}: the folder {str(parent)!r} is missing")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ConfigurationError(f"cannot write to {flag} {value!r}: {str(parent)!r} is read-only")


def require_ros() -> None:
    """MissingDependencyError at once when the ``ros`` extra (``rosbags``) is missing."""
    from lapctl.runtime.bag import typestore

    typestore()


def require_rerun() -> None:
    """MissingDependencyError at once when the ``viewer`` extra (``rerun-sdk``) is missing."""
    from lapctl.runtime.viewer import import_rerun

    import_rerun()


def bag_name(label: str, task: str, scenario: str, trajectory: str | None, seed: int) -> str:
    """The folder name of a recorded episode: ``<controller>_<task>_<scenario>[_<trajectory>]_seed<seed>``.

    >>> bag_name("ibvs-gated", "track", "B", "line", 7)
    'ibvs-gated_track_B_line_seed7'
    >>> bag_name("random", "recover", "A", "-", 3)
    'random_recover_A_seed3'

    Raises:
        ConfigurationError: A label (a ``--dqn-models`` name) that cannot name a folder.
    """
    import re

    if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9._-]*", label):
        raise ConfigurationError(
            f"{label!r} cannot name a bag folder (letters, digits, '.', '_' and '-' only)"
        )
    parts = [label, task, scenario, *([] if trajectory in (None, "-") else [str(trajectory)])]
    return "_".join([*parts, f"seed{seed}"])


def open_writers(
    stack: contextlib.ExitStack[Any],
    bag: Path | None,
    rrd: Path | None,
    *,
    camera: Any = None,
    arm: Any = None,
    image_format: ImageFormat = "raw",
) -> list[Any]:
    """The bag and Rerun writers asked for (each replacing what is there), entered in ``stack``.

    Each appears whole when ``stack`` closes, and not at all when it closes with an exception.
    """
    writers: list[Any] = []
    if bag is not None:
        from lapctl.runtime.bag import BagWriter

        writer = BagWriter(bag, camera=camera, arm=arm, image_format=image_format, overwrite=True)
        writers.append(stack.enter_context(writer))
    if rrd is not None:
        from lapctl.runtime.viewer import RerunWriter

        writers.append(
            stack.enter_context(RerunWriter(rrd, arm=arm, camera=camera, overwrite=True))
        )
    return writers
