"""The one estimate type: where the instrument is in the image, and how sure we are.

Vision produces it, :func:`lapctl.decision.decide` reads it and the IBVS
policies servo on it; a ground-truth reading (the oracle, the DQN's training
labels) is one too, built by :meth:`InstrumentEstimate.from_features`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from lapctl._validation import as_finite_vector, is_number
from lapctl.camera import CameraIntrinsics
from lapctl.errors import VisionError
from lapctl.vision.frames import Window, check_window

__all__ = ["InstrumentEstimate"]


def _frozen(a: np.ndarray) -> np.ndarray:
    try:
        out = np.array(a, dtype=np.float64, copy=True)
    except (TypeError, ValueError) as exc:
        raise VisionError(f"InstrumentEstimate needs numbers, got {a!r:.60}") from exc
    out.setflags(write=False)
    return out


def _window(window: object) -> Window | None:
    """``window`` as ``None`` or four Python ints ``(x, y, w, h)`` with ``w, h >= 1``."""
    return None if window is None else check_window(window, "window")


@dataclass(frozen=True, eq=False)
class InstrumentEstimate:
    """Estimate of the marker (or the instrument tip) in one frame.

    When the target is lost (``found`` is ``False``) every number is zero and
    ``window`` is ``None``, never NaN: a consumer must look at ``found`` first.

    Attributes:
        found: Whether the target was found in this frame.
        center: Centre ``(u, v)`` in pixels, shape ``(2,)``, read-only.
        major: Full major axis of the fitted ellipse (px).
        minor: Full minor axis (px).
        angle: Direction of the major axis (rad, from ``+u`` towards ``+v``).
        confidence: Mean back-projected probability inside the fitted ellipse, in [0, 1].
        features: ``(x, y, size)``, shape ``(3,)``, read-only: the normalised
            image coordinates of :mod:`lapctl.task`, ``x = (u - cx) / (W / 2)``,
            ``y = (v - cy) / (H / 2)``, ``size = major / W``.
        window: Tracking window ``(x, y, w, h)`` after this frame, or ``None``.
        mass: Back-projected mass (sum of probabilities, in pixels of probability 1).

    Example:
        >>> est = InstrumentEstimate.not_found()
        >>> est.found, est.features.tolist()
        (False, [0.0, 0.0, 0.0])
    """

    found: bool
    center: np.ndarray
    major: float
    minor: float = 0.0
    angle: float = 0.0
    confidence: float = 0.0
    features: np.ndarray = field(default_factory=lambda: np.zeros(3))
    window: Window | None = None
    mass: float = 0.0

    def __post_init__(self) -> None:
        if not isinstance(self.found, (bool, np.bool_)):
            raise VisionError(f"found must be true or false, got {self.found!r}")
        object.__setattr__(self, "found", bool(self.found))
        object.__setattr__(self, "center", _frozen(self.center))
        object.__setattr__(self, "features", _frozen(self.features))
        numbers = ("major", "minor", "angle", "confidence", "mass")
        for name in numbers:
            value = getattr(self, name)
            if not is_number(value):
                raise VisionError(f"{name} must be a number, got {value!r}")
            object.__setattr__(self, name, float(value))
        if self.center.shape != (2,) or self.features.shape != (3,):
            raise VisionError(
                f"InstrumentEstimate needs center (2,) and features (3,), got "
                f"{self.center.shape} and {self.features.shape}"
            )
        values = (*self.center, *self.features, *(getattr(self, n) for n in numbers))
        if not np.all(np.isfinite(values)):
            raise VisionError("InstrumentEstimate values must be finite (never NaN)")
        if min(self.major, self.minor, self.mass) < 0.0 or not 0.0 <= self.confidence <= 1.0:
            raise VisionError(
                "InstrumentEstimate needs major, minor and mass >= 0 and confidence in [0, 1], "
                f"got {self.major}, {self.minor}, {self.mass} and {self.confidence}"
            )
        object.__setattr__(self, "window", _window(self.window))

    @classmethod
    def not_found(cls) -> InstrumentEstimate:
        """The documented estimate of a lost target: ``found=False`` and zeros."""
        return cls(False, np.zeros(2), 0.0)

    @classmethod
    def from_ellipse(
        cls,
        camera: CameraIntrinsics,
        ellipse: tuple[ArrayLike, float, float, float],
        confidence: float,
        window: Window | None,
        mass: float,
    ) -> InstrumentEstimate:
        """A found estimate of ``ellipse`` ``(center, major, minor, angle)`` in ``camera``'s image."""
        center, major, minor, angle = ellipse
        center = np.asarray(center, dtype=np.float64)
        xy = camera.pixels_to_features(center)
        features = np.array([xy[0], xy[1], major / camera.width])
        return cls(True, center, major, minor, angle, confidence, features, window, mass)

    @classmethod
    def from_features(
        cls, features: ArrayLike, width: int, height: int | None = None
    ) -> InstrumentEstimate:
        """An estimate read off known features (ground truth), for a ``width × height`` image.

        Found (``confidence`` 1) when the features are three finite numbers
        with ``size > 0``; otherwise :meth:`not_found`.

        Args:
            features: ``(x, y, size)`` in normalised image coordinates.
            width: Image width (px).
            height: Image height (px); ``width`` when ``None`` (square frames).

        Raises:
            VisionError: When ``features`` is not three numbers or the image
                size is not an integer in [8, 4096].

        Example:
            >>> est = InstrumentEstimate.from_features([0.5, 0.0, 0.25], 128)
            >>> est.found, est.center.tolist(), est.major
            (True, [95.5, 63.5], 32.0)
            >>> InstrumentEstimate.from_features([np.inf, 0.0, 0.2], 128).found
            False
        """
        f = as_finite_vector(features, 3, "features (x, y, size)", VisionError, finite=False)
        try:
            camera = CameraIntrinsics(width, width if height is None else height)
        except ValueError as exc:
            raise VisionError(str(exc)) from exc
        if not (np.isfinite(f).all() and f[2] > 0.0):
            return cls.not_found()
        return cls(
            True,
            camera.features_to_pixels(f[:2]),
            float(f[2] * camera.width),
            confidence=1.0,
            features=f,
        )
