"""lapctl: automatic laparoscope pose adjustment.

Importing :mod:`lapctl` registers the Gymnasium environments
``lapctl/LapRecover-v0`` and ``lapctl/LapTrack-v0`` and re-exports the working
API, lazily (PEP 562): :func:`make_policy`, :func:`make_env`,
:class:`LaparoscopeArm`, the env ids, :class:`TaskSpec` and
:class:`LapctlError`. Heavy dependencies (Pinocchio, PyBullet, torch, Ray) are
imported only when such a name is first used, an environment is made or a
model is loaded, so ``import lapctl.vision`` needs only numpy and OpenCV.

>>> import lapctl
>>> lapctl.RECOVER_ENV_ID, lapctl.TRACK_ENV_ID
('lapctl/LapRecover-v0', 'lapctl/LapTrack-v0')
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from lapctl.errors import LapctlError
from lapctl.sim.registration import register_envs

if TYPE_CHECKING:  # pragma: no cover
    from lapctl.kinematics import LaparoscopeArm
    from lapctl.policies import make_policy
    from lapctl.task import ENV_IDS, RECOVER_ENV_ID, TRACK_ENV_ID, TaskSpec, make_env

__version__ = "0.1.0"

#: Public name -> module that defines it (imported on first use).
_LAZY: dict[str, str] = {
    "make_policy": "lapctl.policies",
    "make_env": "lapctl.task",
    "LaparoscopeArm": "lapctl.kinematics",
    "TaskSpec": "lapctl.task",
    "ENV_IDS": "lapctl.task",
    "RECOVER_ENV_ID": "lapctl.task",
    "TRACK_ENV_ID": "lapctl.task",
}

__all__ = [
    "LapctlError",
    "__version__",
    "make_policy",
    "make_env",
    "LaparoscopeArm",
    "TaskSpec",
    "ENV_IDS",
    "RECOVER_ENV_ID",
    "TRACK_ENV_ID",
]


def __getattr__(name: str) -> Any:
    """Import a re-exported name on first use (PEP 562)."""
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'lapctl' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    """The module's names, with the lazy re-exports."""
    return sorted(set(globals()) | set(__all__))


register_envs()
