"""lapctl: automatic laparoscope pose adjustment.

Importing :mod:`lapctl` registers the Gymnasium environments
``lapctl/LapRecover-v0`` and ``lapctl/LapTrack-v0``; heavy dependencies
(PyBullet, torch, Ray) are imported only when an environment or model is made.
"""

from __future__ import annotations

from lapctl.errors import LapctlError
from lapctl.sim.registration import register_envs

__version__ = "0.1.0"
__all__ = ["LapctlError", "__version__"]

register_envs()
