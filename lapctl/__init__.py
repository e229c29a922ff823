"""lapctl: automatic laparoscope pose adjustment.

Importing :mod:`lapctl` registers the Gymnasium environments
``lapctl/LapRecover-v0`` and ``lapctl/LapTrack-v0``; heavy dependencies
(PyBullet, torch, Ray) are imported only by the modules that need them.
"""

from __future__ import annotations

from lapctl.errors import LapctlError

__version__ = "0.1.0"
__all__ = ["LapctlError", "__version__"]


def _register_envs() -> None:
    try:
        from lapctl.sim.registration import register_envs
    except ImportError:  # the simulator is not built yet in this checkout
        return
    register_envs()


_register_envs()
