"""Move labels for the supervised move head, from the simulator's ground truth.

The label is :func:`lapctl.decision.decide` on the ground-truth features in
``info`` (training only) with ``moving=True``: 1 (*move*) while any feature is
outside the env's tolerance box (the decision module's defaults when ``info``
lacks it), else 0; without features, ``info["in_tolerance"]`` decides.

>>> move_label({"features": [0.0, 0.0, 0.15]}), move_label({"features": [0.5, 0.0, 0.15]})
(0, 1)
>>> move_label({"in_tolerance": False})
1
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from lapctl.decision import DEFAULT_SIZE_TARGET, DEFAULT_TOLERANCE, Thresholds, decide
from lapctl.task import INSTRUMENT_NAMES
from lapctl.vision.estimate import InstrumentEstimate

__all__ = ["move_label", "feature_target", "is_hard_start", "episode_success"]

#: Image width the ground-truth estimate's pixel fields are given in; the
#: label reads only its features, which do not depend on it.
_LABEL_IMAGE_SIZE = 128


def _thresholds(info: Mapping[str, Any]) -> Thresholds:
    target = np.asarray(info.get("target_features", (0.0, 0.0, DEFAULT_SIZE_TARGET)), float)
    tol = np.asarray(info.get("tolerance", DEFAULT_TOLERANCE), float)
    return Thresholds.from_tolerance(
        (float(tol[0]), float(tol[1]), float(tol[2])),
        size_target=float(target[2]),
        x_target=float(target[0]),
        y_target=float(target[1]),
    )


def _task_in_view(info: Mapping[str, Any]) -> bool:
    """Whether what the task needs in view is (two instruments: both, or the focused one).

    One instrument's ``info`` has no ``instruments``: always true here (its
    features say whether the marker is seen).
    """
    if "instruments" not in info:
        return True
    focus = info.get("focus", "midpoint")
    if focus == "midpoint":
        return bool(info.get("both_in_view", True))
    return bool(info["instruments"][INSTRUMENT_NAMES.index(focus)].get("visible", True))


def move_label(info: Mapping[str, Any]) -> int:
    """Return 1 if the arm should move (instrument outside tolerance), else 0.

    Two instruments: ``info["features"]`` are the task's (the pair's, or the
    focused instrument's, with the env's target and tolerance), and the label
    is 1 too while what the task needs in view is not (``info["both_in_view"]``,
    or the focused one's ``visible``).
    """
    if not _task_in_view(info):
        return 1
    if "features" in info:
        est = InstrumentEstimate.from_features(info["features"], _LABEL_IMAGE_SIZE)
        if not est.found:  # a marker the camera cannot see: the arm must move
            return 1
        return int(decide(est, _thresholds(info), moving=True).move)
    if "in_tolerance" in info:
        return 0 if bool(info["in_tolerance"]) else 1
    return 1


#: Half-widths of the default failure box: the scale of :func:`feature_target`.
_FEATURE_SCALE = np.array([0.9, 0.9, 0.1])


def feature_target(info: Mapping[str, Any]) -> np.ndarray:
    """Ground-truth features as the regression target of the feature head (training only).

    ``(features - target) / half-width of the default failure box`` (0.9, 0.9,
    0.1), so that each lies in [-1, 1] while the marker is inside the box;
    NaN where the env reports no finite features (``float32``, ``(3,)``).

    >>> feature_target({"features": [0.45, 0.0, 0.2], "target_features": [0, 0, 0.15]})
    array([0.5, 0. , 0.5], dtype=float32)
    """
    f = info.get("features")
    if f is None:
        return np.full(3, np.nan, dtype=np.float32)
    arr = np.asarray(f, dtype=float).reshape(-1)[:3]
    target = np.asarray(info.get("target_features", (0.0, 0.0, DEFAULT_SIZE_TARGET)), float)
    out = (arr - target) / _FEATURE_SCALE
    return np.where(np.isfinite(out), out, np.nan).astype(np.float32)


#: A hard start's size error, as a fraction of the failure box's half-width on size.
HARD_START_SIZE = 0.7
#: A hard start's x or y error, as a fraction of the box's half-width.
HARD_START_BORDER = 0.85


def is_hard_start(info: Mapping[str, Any]) -> bool:
    """Whether a start is hard: a large marker near the border of the view.

    True when, in the scale of :func:`feature_target`, the size error is above
    ``HARD_START_SIZE`` and the x or the y error above ``HARD_START_BORDER``.

    >>> is_hard_start({"features": [0.1, 0.8, 0.23]}), is_hard_start({"features": [0.1, 0.8, 0.15]})
    (True, False)
    >>> is_hard_start({})
    False
    """
    t = feature_target(info)
    if not np.all(np.isfinite(t)):
        return False
    return bool(t[2] > HARD_START_SIZE and max(abs(t[0]), abs(t[1])) > HARD_START_BORDER)


def episode_success(info: Mapping[str, Any], terminated: bool, reward: float) -> bool:
    """Whether an episode that ended with this step succeeded: ``info["success"]``.

    An env without that key succeeded when it terminated on a positive reward.

    >>> episode_success({"success": False}, True, 3.0), episode_success({}, True, 3.0)
    (False, True)
    """
    return bool(info.get("success", terminated and reward > 0))
