"""Pose of the surgical instrument, which pivots about its own trocar."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from lapctl.errors import SimulationError

__all__ = [
    "InstrumentModel",
    "INSTRUMENT_TROCAR",
    "CLUTTER_TROCAR",
    "PAIR_TROCAR",
    "MARKER_OFFSET_M",
    "MARKER_DIAMETER_M",
]

#: The instrument's own trocar (world, m): 90 mm and 70 mm off the scope's trocar.
INSTRUMENT_TROCAR = np.array([0.09, 0.07, 0.15])
INSTRUMENT_TROCAR.setflags(write=False)
#: The trocar of the second tracked instrument (``instruments=2``, ``"right"``; world, m):
#: :data:`INSTRUMENT_TROCAR` mirrored about ``y = 0``, so that the shafts do not cross
#: (``docs/concepts/two_instruments.rst``, "The instruments").
PAIR_TROCAR = np.array([0.09, -0.07, 0.15])
PAIR_TROCAR.setflags(write=False)
#: The trocar of scenario D's second, untracked instrument (world, m), on the other side.
CLUTTER_TROCAR = np.array([-0.09, -0.06, 0.15])
CLUTTER_TROCAR.setflags(write=False)
#: The marker disc's centre lies this far behind the tool tip, along the shaft.
MARKER_OFFSET_M = 0.025
#: Diameter of the circular marker disc (instrument.urdf).
MARKER_DIAMETER_M = 0.012


class InstrumentModel:
    """Instrument geometry: the shaft always passes through the instrument trocar.

    The instrument is placed by the world position of its marker centre; the
    shaft direction follows from the trocar, so the pose has the three degrees
    of freedom that matter for the view (pivot about the trocar, insertion).

    Args:
        trocar: The instrument's trocar (world, m; default :data:`INSTRUMENT_TROCAR`).
    """

    marker_offset_m = MARKER_OFFSET_M
    marker_diameter_m = MARKER_DIAMETER_M

    def __init__(self, trocar: ArrayLike = INSTRUMENT_TROCAR) -> None:
        t = np.array(trocar, dtype=float)
        if t.shape != (3,) or not np.isfinite(t).all():
            raise SimulationError(f"trocar must be a finite 3-vector, got {trocar!r}")
        t.setflags(write=False)
        self.trocar = t

    def pose_from_marker(self, marker_world: ArrayLike) -> np.ndarray:
        """4×4 ``world_T_instrument`` (tip frame, z along the shaft out of the patient).

        >>> T = InstrumentModel().pose_from_marker([0.0, 0.0, 0.05])
        >>> bool(abs(np.linalg.det(T[:3, :3]) - 1) < 1e-12)
        True
        """
        m = np.asarray(marker_world, dtype=float)
        axis = self.trocar - m
        n = np.linalg.norm(axis)
        if not np.isfinite(n) or n < 1e-6:
            raise SimulationError(
                f"marker position {m.tolist()} coincides with the instrument trocar"
            )
        z = axis / n
        # any x orthogonal to z, chosen continuously: project the world x axis
        ref = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        x = ref - np.dot(ref, z) * z
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        T = np.eye(4)
        T[:3, 0], T[:3, 1], T[:3, 2] = x, y, z
        T[:3, 3] = m - self.marker_offset_m * z
        return T

    def marker_rim(self, world_T_instrument: np.ndarray, n_points: int = 72) -> np.ndarray:
        """(n_points, 3) world points on the marker disc's rim."""
        T = world_T_instrument
        centre = self.marker_centre(T)
        angles = np.linspace(0.0, 2 * np.pi, n_points, endpoint=False)
        r = self.marker_diameter_m / 2
        return centre + r * (
            np.cos(angles)[:, None] * T[:3, 0] + np.sin(angles)[:, None] * T[:3, 1]
        )

    def marker_centre(self, world_T_instrument: np.ndarray) -> np.ndarray:
        """World position of the marker centre."""
        return world_T_instrument[:3, 3] + self.marker_offset_m * world_T_instrument[:3, 2]
