"""Move labels for the supervised move head, from the simulator's ground truth.

Label 1 (*move*) when the instrument is outside the success box, 0 (*no
move*) inside it. The env says so in ``info["in_tolerance"]``; without it the
label is computed from ``info["features"]`` (x, y, size) against the default
target (0, 0, 0.15) and tolerances (0.2, 0.2, 0.06) (full widths).

>>> move_label({"in_tolerance": True}), move_label({"features": [0.5, 0.0, 0.15]})
(0, 1)
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["move_label", "DEFAULT_TARGET", "DEFAULT_TOLERANCE"]

#: Target features (x0, y0, size0) when ``info`` does not say otherwise.
DEFAULT_TARGET: tuple[float, float, float] = (0.0, 0.0, 0.15)
#: Full widths of the success box (t_x, t_y, t_size).
DEFAULT_TOLERANCE: tuple[float, float, float] = (0.2, 0.2, 0.06)


def move_label(info: Mapping[str, Any]) -> int:
    """Return 1 if the arm should move (instrument outside tolerance), else 0."""
    if "in_tolerance" in info:
        return 0 if bool(info["in_tolerance"]) else 1
    if "features" in info:
        f = np.asarray(info["features"], dtype=np.float64)
        target = np.asarray(info.get("target_features", DEFAULT_TARGET), dtype=np.float64)
        tol = np.asarray(info.get("tolerance", DEFAULT_TOLERANCE), dtype=np.float64)
        return 0 if bool(np.all(np.abs(f - target) <= tol / 2)) else 1
    return 1
