"""Where the control loop's frames come from: the simulator, an OpenCV capture, a ROS 2 bag.

A source is any object with ``read()`` and ``close()`` (:class:`Source`):
``read()`` returns the next :class:`Frame`, stamped on the loop's clock, or a
:class:`NoFrame` marker. :class:`SimSource` reads a lapctl env,
:class:`OpenCVSource` a camera or video file, :class:`BagSource` the images of
a ROS 2 bag (:doc:`/concepts/runtime`).
"""

from __future__ import annotations

import enum
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from lapctl._validation import check_seed, is_integer, is_number
from lapctl.errors import ConfigurationError, SimulationError, VisionError

if TYPE_CHECKING:  # pragma: no cover
    import gymnasium as gym

__all__ = [
    "Frame",
    "NoFrame",
    "Source",
    "SimSource",
    "OpenCVSource",
    "BagSource",
    "check_image",
]

Clock = Callable[[], float]


def _check_size(size: Any) -> tuple[int, int] | None:
    if size is None:
        return None
    ok = (
        isinstance(size, tuple)
        and len(size) == 2
        and all(isinstance(v, int) and not isinstance(v, bool) and v >= 8 for v in size)
    )
    if not ok:
        raise ConfigurationError(f"size must be (width, height), each >= 8, got {size!r}")
    return size


def _resized(rgb: np.ndarray, size: tuple[int, int] | None) -> np.ndarray:
    if size is None or (rgb.shape[1], rgb.shape[0]) == size:
        return rgb
    import cv2

    return cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)


def check_image(image: Any, what: str = "frame") -> np.ndarray:
    """``image`` as a uint8 RGB array ``(H, W, 3)``, or :class:`~lapctl.errors.VisionError`."""
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8:
        kind = image.dtype if isinstance(image, np.ndarray) else type(image).__name__
        raise VisionError(f"{what} must be a uint8 RGB array (H, W, 3), got {kind}")
    if image.ndim != 3 or image.shape[2] != 3:
        raise VisionError(f"{what} must be a uint8 RGB array (H, W, 3), got shape {image.shape}")
    if image.size == 0:
        raise VisionError(f"{what} is empty: shape {image.shape}")
    return image


@dataclass(frozen=True, eq=False)
class Frame:
    """One camera frame.

    Attributes:
        image: uint8 RGB ``(H, W, 3)``, as the envs render them.
        stamp: Capture time (s) on the loop's clock (monotonic).
        index: Frame number in its source, from 0.
        truth: The simulator's ground truth (the env's ``info``) for a
            simulated frame, ``None`` for a camera. Only an oracle controller
            reads it.
    """

    image: np.ndarray
    stamp: float
    index: int
    truth: Mapping[str, Any] | None = None

    def __post_init__(self) -> None:
        check_image(self.image)
        if not (is_number(self.stamp) and math.isfinite(self.stamp)):
            raise VisionError(f"a frame's stamp must be a finite number (s), got {self.stamp!r}")


class NoFrame(enum.Enum):
    """What :meth:`Source.read` returns instead of a frame."""

    #: No new frame this cycle (a dropped frame, a camera that has not delivered yet).
    DROPPED = "dropped"
    #: The footage is over; no frame will come.
    ENDED = "ended"


@runtime_checkable
class Source(Protocol):
    """A camera: the control loop calls ``read()`` once per cycle."""

    def read(self) -> Frame | NoFrame:
        """The newest frame, or :attr:`NoFrame.DROPPED` / :attr:`NoFrame.ENDED`."""
        ...

    def close(self) -> None:
        """Release the camera, file or simulator."""
        ...


class SimSource:
    """The frames of a lapctl env; :class:`~lapctl.runtime.drivers.SimDriver` moves its arm.

    The source resets the env; each env step (a command or hold of the
    driver) makes one frame, which ``read()`` returns once (then
    :attr:`NoFrame.DROPPED`), stamped when read. At the episode's end
    ``read()`` returns :attr:`NoFrame.ENDED`; the last observation is not
    acted on, as in :func:`lapctl.evaluation.episode.run_episode`.

    Args:
        env: A lapctl env (``make_env(..., action_mode="continuous")``).
        seed: Seed of the episode.
        clock: The loop's clock (monotonic seconds).

    Raises:
        ConfigurationError: For an env that is not a continuous lapctl env, or a bad seed.
    """

    def __init__(
        self, env: gym.Env[Any, Any], seed: int | None = 0, clock: Clock = time.monotonic
    ) -> None:
        unwrapped = getattr(env, "unwrapped", None)
        if getattr(unwrapped, "action_mode", None) != "continuous":
            raise ConfigurationError(
                "SimSource needs a lapctl env with action_mode='continuous', got "
                f"{type(unwrapped).__name__}"
            )
        self.env = env
        self.arm: Any = unwrapped.arm  # type: ignore[union-attr]
        self._clock = clock
        obs, info = env.reset(seed=check_seed(seed))
        self._obs: np.ndarray | None = obs
        self._info: dict[str, Any] = info
        self._index = 0
        self._done = False
        self._closed = False

    @classmethod
    def from_task(
        cls,
        task: str = "track",
        scenario: str = "A",
        *,
        image_size: int = 128,
        trajectory: str | None = None,
        max_steps: int | None = None,
        seed: int | None = 0,
        clock: Clock = time.monotonic,
        **env_kwargs: Any,
    ) -> SimSource:
        """A source on a new continuous env of ``task`` (:func:`lapctl.task.make_env`)."""
        from lapctl.task import make_env

        env = make_env(
            task, scenario, "continuous", image_size, trajectory, max_steps=max_steps, **env_kwargs
        )
        try:
            return cls(env, seed=seed, clock=clock)
        except BaseException:
            env.close()
            raise

    @property
    def ended(self) -> bool:
        """Whether the episode is over (or the source closed): the arm can no longer move."""
        return self._done or self._closed

    @property
    def info(self) -> dict[str, Any]:
        """The env's ``info`` after the last step (a copy)."""
        return dict(self._info)

    def step(self, action: np.ndarray) -> None:
        """Step the env with a continuous ``action`` (the driver calls this)."""
        if self._closed:
            raise SimulationError("the simulator source is closed")
        if self._done:
            raise SimulationError("the simulated episode has ended; the arm cannot move")
        obs, _, terminated, truncated, info = self.env.step(action)
        self._obs, self._info = obs, info
        self._done = bool(terminated or truncated)

    def read(self) -> Frame | NoFrame:
        """The frame of the last step (once), :attr:`NoFrame.DROPPED` or :attr:`NoFrame.ENDED`."""
        if self._done or self._closed:
            return NoFrame.ENDED
        if self._obs is None:
            return NoFrame.DROPPED
        frame = Frame(self._obs, self._clock(), self._index, truth=self._info)
        self._obs = None
        self._index += 1
        return frame

    def close(self) -> None:
        """Close the env."""
        if not self._closed:
            self._closed = True
            self.env.close()


class OpenCVSource:
    """Frames from ``cv2.VideoCapture``: a camera (device index) or a video file.

    A video file ends (:attr:`NoFrame.ENDED`) after its last frame; a camera
    that delivers nothing gives :attr:`NoFrame.DROPPED`. Frames are converted
    to RGB, resized to ``size`` when given, and stamped when ``cap.read()`` returns.

    Args:
        spec: A device index (``0``, or the string ``"0"``) or a video file path.
        size: ``(width, height)`` to resize every frame to, or ``None``.
        clock: The loop's clock.

    Raises:
        ConfigurationError: For a missing file or a bad ``size``.
        VisionError: When OpenCV cannot open the camera or file.
    """

    def __init__(
        self,
        spec: int | str | Path,
        *,
        size: tuple[int, int] | None = None,
        clock: Clock = time.monotonic,
    ) -> None:
        import cv2

        device: int | None = None
        if is_integer(spec):
            device = int(spec)
        elif isinstance(spec, str) and spec.isdigit():
            device = int(spec)
        elif not isinstance(spec, (str, Path)):
            raise ConfigurationError(f"spec must be a device index or a path, got {spec!r}")
        self.size = _check_size(size)
        self.is_file = device is None
        if device is None:
            path = Path(str(spec))
            if not path.is_file():
                raise ConfigurationError(f"video file {str(path)!r} does not exist")
            cap = cv2.VideoCapture(str(path))
            what = f"the video {str(path)!r}"
        else:
            cap = cv2.VideoCapture(device)
            what = f"camera {device}"
        if not cap.isOpened():
            cap.release()
            raise VisionError(f"OpenCV cannot open {what}")
        self._cap = cap
        self._what = what
        self._clock = clock
        self._index = 0
        self._ended = False

    def read(self) -> Frame | NoFrame:
        """The next frame (see the class docstring)."""
        import cv2

        if self._ended:
            return NoFrame.ENDED
        try:
            ok, bgr = self._cap.read()
        except cv2.error as exc:
            raise VisionError(f"OpenCV failed to read {self._what}: {exc.msg.strip()}") from exc
        stamp = self._clock()
        if not ok or bgr is None:
            if self.is_file:
                self._ended = True
                return NoFrame.ENDED
            return NoFrame.DROPPED
        if bgr.ndim == 2:
            rgb = cv2.cvtColor(bgr, cv2.COLOR_GRAY2RGB)
        else:
            rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        frame = Frame(np.ascontiguousarray(_resized(rgb, self.size)), stamp, self._index)
        self._index += 1
        return frame

    def close(self) -> None:
        """Release the capture."""
        self._ended = True
        self._cap.release()


class BagSource:
    """The images of one topic of a ROS 2 bag, in the order they were recorded.

    Each ``read()`` returns the next image (as a video file gives its next
    frame), stamped when it is read; :attr:`NoFrame.ENDED` after the last.
    The recorded time of the last frame read is :attr:`recorded_stamp_ns`.

    Args:
        path: A rosbag2 folder (with ``metadata.yaml``) or an ``.mcap`` file.
        topic: The image topic; the bag's first image topic when ``None``.
        size: ``(width, height)`` to resize every frame to, or ``None``.
        clock: The loop's clock.

    Raises:
        BagError: For a missing or corrupt bag; BagTopicError for a topic it lacks.
        MissingDependencyError: Without ``rosbags`` (``pip install 'lapctl[ros]'``).
    """

    def __init__(
        self,
        path: str | Path,
        *,
        topic: str | None = None,
        size: tuple[int, int] | None = None,
        clock: Clock = time.monotonic,
    ) -> None:
        from lapctl.runtime.bag import BagReader

        self.size = _check_size(size)
        self._reader = BagReader(path)
        try:
            self._images = iter(self._reader.images(topic))
        except BaseException:
            self._reader.close()
            raise
        self._clock = clock
        self._index = 0
        self._ended = False
        self.recorded_stamp_ns: int | None = None

    def read(self) -> Frame | NoFrame:
        """The next image of the topic, or :attr:`NoFrame.ENDED`."""
        if self._ended:
            return NoFrame.ENDED
        item = next(self._images, None)
        if item is None:
            self.close()
            return NoFrame.ENDED
        self.recorded_stamp_ns = int(item.stamp_ns)
        image = np.ascontiguousarray(_resized(check_image(item.image, "a bag image"), self.size))
        frame = Frame(image, self._clock(), self._index)
        self._index += 1
        return frame

    def close(self) -> None:
        """Close the bag."""
        self._ended = True
        self._reader.close()
