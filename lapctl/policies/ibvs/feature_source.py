"""Where the IBVS controller gets its image features from: the tracker, or ground truth.

A feature source turns an observation (and the env's ``info``) into an
:class:`~lapctl.vision.InstrumentEstimate`, the one estimate type that vision,
decision and policies share. The controller never looks at ground truth unless
it is given :class:`OracleFeatureSource`, which the oracle policy (named so)
uses.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any, Protocol, runtime_checkable

import numpy as np

from lapctl.errors import ConfigurationError, VisionError
from lapctl.vision.estimate import InstrumentEstimate

__all__ = [
    "FeatureSource",
    "TrackerFeatureSource",
    "OracleFeatureSource",
    "feature_source_or_tracker",
]

_NOT_FOUND = InstrumentEstimate.not_found()


@runtime_checkable
class FeatureSource(Protocol):
    """Produces the features the IBVS law servoes on."""

    def reset(self) -> None:
        """Forget everything (a new episode starts)."""
        ...

    def read(self, observation: np.ndarray, info: Mapping[str, Any]) -> InstrumentEstimate:
        """The estimate of this frame."""
        ...


class TrackerFeatureSource:
    """Features from a vision tracker, built lazily on the first frame of an episode.

    The tracker is made by ``tracker_factory(frame)`` (by default
    :meth:`lapctl.vision.MarkerTracker.from_reference`, which learns the marker's
    colour from that frame) and then fed every frame with ``update(frame)``. When
    the factory cannot find the marker (:class:`~lapctl.errors.VisionError`) the
    reading is "not found" and the factory is tried again on the next frame.

    Args:
        tracker_factory: Callable ``frame -> tracker`` whose ``update(frame)``
            returns an :class:`~lapctl.vision.InstrumentEstimate`.
        **tracker_options: Passed to the default factory.
    """

    def __init__(
        self, tracker_factory: Callable[[np.ndarray], Any] | None = None, **tracker_options: Any
    ) -> None:
        if tracker_factory is not None and not callable(tracker_factory):
            raise ConfigurationError(f"tracker_factory must be callable, got {tracker_factory!r}")
        if tracker_factory is not None and tracker_options:
            raise ConfigurationError("tracker_options apply only to the default tracker factory")
        self._factory = tracker_factory
        self._options = dict(tracker_options)
        self._tracker: Any = None

    def reset(self) -> None:
        """Drop the tracker; the next frame builds a new one."""
        self._tracker = None

    def _make(self, frame: np.ndarray) -> Any:
        if self._factory is not None:
            return self._factory(frame)
        from lapctl.vision import MarkerTracker  # OpenCV only when a tracker is needed

        return MarkerTracker.from_reference(frame, **self._options)

    def read(self, observation: np.ndarray, info: Mapping[str, Any]) -> InstrumentEstimate:
        """Track the marker in ``observation`` (``info`` is not read).

        The tracker's estimate, or :meth:`InstrumentEstimate.not_found` when
        it is lost or reports no positive size.
        """
        if self._tracker is None:
            try:
                self._tracker = self._make(observation)
            except VisionError:
                return _NOT_FOUND
        est = self._tracker.update(observation)
        if not isinstance(est, InstrumentEstimate):
            raise ConfigurationError(
                f"the tracker's update() must return an InstrumentEstimate, got {est!r:.60}"
            )
        if not est.found or not est.features[2] > 0.0:
            return _NOT_FOUND
        return est


class OracleFeatureSource:
    """Ground-truth features ``info["features"]`` (for the oracle policy only).

    The estimate is :meth:`InstrumentEstimate.from_features` in the
    observation's pixels.

    Example:
        >>> import numpy as np
        >>> OracleFeatureSource().read(np.zeros((8, 8, 3), np.uint8),
        ...                            {"features": [0.1, 0.0, 0.2]}).features.tolist()
        [0.1, 0.0, 0.2]
    """

    def reset(self) -> None:
        """Nothing to forget."""

    def read(self, observation: np.ndarray, info: Mapping[str, Any]) -> InstrumentEstimate:
        """Read ``info["features"]``; a marker outside the image reads as not found."""
        if "features" not in info:
            raise ConfigurationError(
                "the oracle needs info['features'] (the ground-truth x, y, size); "
                f"info has: {', '.join(map(str, info))}"
            )
        try:
            f = np.array(info["features"], dtype=float)
        except (TypeError, ValueError) as exc:
            raise ConfigurationError("info['features'] must be 3 numbers (x, y, size)") from exc
        if f.shape != (3,):
            raise ConfigurationError(f"info['features'] must have shape (3,), got {f.shape}")
        shape = np.shape(observation)
        if len(shape) != 3:
            raise ConfigurationError(f"observation must be an image (H, W, 3), got shape {shape}")
        try:
            return InstrumentEstimate.from_features(f, int(shape[1]), int(shape[0]))
        except VisionError as exc:
            raise ConfigurationError(f"observation of shape {shape}: {exc}") from exc


def feature_source_or_tracker(feature_source: Any) -> FeatureSource:
    """``feature_source``, or a new :class:`TrackerFeatureSource` when it is ``None``.

    Raises:
        ConfigurationError: When ``feature_source`` has no ``reset()`` and
            ``read(observation, info)``.
    """
    source = feature_source if feature_source is not None else TrackerFeatureSource()
    if not isinstance(source, FeatureSource):
        raise ConfigurationError(
            f"feature_source must have reset() and read(observation, info), got {feature_source!r}"
        )
    return source
