"""Recording an episode step by step: the control clock, one step's record, the recording wrapper.

:class:`EpisodeRecorder` is a :class:`gymnasium.Wrapper`: it sees every
observation and ``info`` the env returns and every action it is given, reads
the policy's last estimate and decision, and hands each control step to its
sinks as a :class:`StepRecord` (a ROS 2 bag, :class:`lapctl.runtime.bag.BagWriter`;
a Rerun recording, :class:`lapctl.runtime.viewer.RerunWriter`). The episode is
played by :func:`lapctl.evaluation.episode.run_episode` on the wrapped env, so
recording changes nothing in the episode itself.

Step ``k`` is stamped on the control clock (:class:`ControlClock`) and holds
the frame the policy saw, the arm and ground truth at it, and the estimate,
decision and action made of it (:doc:`/concepts/robot`).

This module imports neither ``rosbags`` nor ``rerun``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np

from lapctl._validation import check_int, is_integer, is_number
from lapctl.decision import MoveDecider, MoveDecision, Thresholds
from lapctl.errors import ConfigurationError
from lapctl.vision.estimate import InstrumentEstimate

if TYPE_CHECKING:  # pragma: no cover
    from lapctl.evaluation.episode import EpisodeResult
    from lapctl.policies.base import Policy
    from lapctl.policies.ibvs.feature_source import FeatureSource
    from lapctl.runtime.bag import ImageFormat

__all__ = [
    "ControlClock",
    "is_decision",
    "StepRecord",
    "StepSink",
    "EpisodeRecorder",
    "policy_readout",
    "RecordedEpisode",
    "record_episode",
    "ReplayResult",
    "replay_episode",
    "same_estimate",
    "same_decision",
]


@dataclass(frozen=True)
class ControlClock:
    """Time stamps of control steps: ``start_ns + round(step × period_s × 1e9)`` nanoseconds.

    Args:
        period_s: Control period (s); :data:`lapctl.sim.envs.CONTROL_PERIOD_S`
            when ``None``.
        start_ns: Stamp of step 0 (ns since the epoch; 0 by default).

    Example:
        >>> ControlClock(0.1, start_ns=5).stamp_ns(3)
        300000005
    """

    period_s: float | None = None
    start_ns: int = 0

    def __post_init__(self) -> None:
        period = self.period_s
        if period is None:
            from lapctl.task import CONTROL_PERIOD_S

            period = CONTROL_PERIOD_S
        if not (is_number(period) and np.isfinite(period) and period > 0):
            raise ConfigurationError(f"period_s must be a number > 0, got {self.period_s!r}")
        object.__setattr__(self, "period_s", float(period))
        object.__setattr__(self, "start_ns", check_int(self.start_ns, "start_ns", 0))

    def stamp_ns(self, step: int) -> int:
        """The stamp of control step ``step`` (>= 0)."""
        step = check_int(step, "step", 0)
        assert self.period_s is not None  # set by __post_init__
        return self.start_ns + round(step * self.period_s * 1e9)


def is_decision(decision: Any) -> bool:
    """Whether ``decision`` is a MoveDecision or a DQN decision (``move``, ``move_probability``, ``action``)."""
    return isinstance(decision, MoveDecision) or all(
        hasattr(decision, a) for a in ("move", "move_probability", "action")
    )


def _copy(a: Any, dtype: Any = np.float64) -> np.ndarray | None:
    if a is None:
        return None
    out = np.array(a, dtype=dtype, copy=True)
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class StepRecord:
    """What one control step recorded; every part but ``step`` and ``stamp_ns`` may be absent.

    Attributes:
        step: Control step index.
        stamp_ns: Its time stamp (:class:`ControlClock`).
        image: The observation, uint8 RGB ``(H, W, 3)``.
        q: Active joint positions (rad, rad, rad, m).
        world_T_camera: Camera pose, 4×4, OpenCV optical frame.
        rcm_error_m: Distance of the scope axis from the trocar (m).
        features: Ground truth ``(x, y, size)`` (may be non-finite: marker out of view).
        in_tolerance: Ground truth: inside the success box.
        out_of_bounds: Ground truth: outside the failure box.
        world_T_instrument: Ground-truth instrument pose, 4×4.
        estimate: The policy's estimate of this frame.
        decision: The policy's decision (a :class:`~lapctl.decision.MoveDecision`,
            or the DQN's :class:`~lapctl.policies.dqn.policy.DQNDecision`).
        action: The action taken on this frame (an int, or a float vector).
        joint_targets: Commanded active joint positions (a runtime driver's command).
    """

    step: int
    stamp_ns: int
    image: np.ndarray | None = None
    q: np.ndarray | None = None
    world_T_camera: np.ndarray | None = None
    rcm_error_m: float | None = None
    features: np.ndarray | None = None
    in_tolerance: bool | None = None
    out_of_bounds: bool | None = None
    world_T_instrument: np.ndarray | None = None
    estimate: InstrumentEstimate | None = None
    decision: Any = None
    action: Any = None
    joint_targets: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.image is not None:
            img = np.asarray(self.image)
            if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
                raise ConfigurationError(
                    f"image must be uint8 RGB (H, W, 3), got {img.dtype} {img.shape}"
                )
            object.__setattr__(self, "image", _copy(img, np.uint8))
        for name in ("q", "world_T_camera", "features", "world_T_instrument", "joint_targets"):
            object.__setattr__(self, name, _copy(getattr(self, name)))
        for name, shape in (("world_T_camera", (4, 4)), ("world_T_instrument", (4, 4))):
            value = getattr(self, name)
            if value is not None and value.shape != shape:
                raise ConfigurationError(f"{name} must have shape {shape}, got {value.shape}")
        if self.estimate is not None and not isinstance(self.estimate, InstrumentEstimate):
            raise ConfigurationError(
                f"estimate must be an InstrumentEstimate, got {type(self.estimate).__name__}"
            )
        if isinstance(self.action, np.ndarray):
            object.__setattr__(self, "action", _copy(self.action))


@runtime_checkable
class StepSink(Protocol):
    """Receives control steps (a bag writer, a Rerun writer, ...)."""

    def write_step(self, record: StepRecord) -> None:
        """Store one step."""
        ...


def policy_readout(policy: Any) -> tuple[InstrumentEstimate | None, Any]:
    """The estimate and decision ``policy`` made of the frame it last acted on.

    Reads the attributes ``last_estimate`` (an
    :class:`~lapctl.vision.InstrumentEstimate`) and ``last_decision`` (a
    :class:`~lapctl.decision.MoveDecision`, or an object with ``move``,
    ``move_probability`` and ``action``: the DQN's); a policy without them
    (the random one) has neither, and their topics stay absent.
    """
    estimate = getattr(policy, "last_estimate", None)
    if not isinstance(estimate, InstrumentEstimate):
        estimate = None
    decision = getattr(policy, "last_decision", None)
    return estimate, decision if is_decision(decision) else None


def _action_value(action: Any) -> Any:
    if is_integer(action):
        return int(action)
    return np.array(action, dtype=np.float64, copy=True)


class EpisodeRecorder(gym.Wrapper[Any, Any, Any, Any]):
    """A wrapper that hands every control step of the env to ``sinks`` (see the module docstring).

    Args:
        env: The env (a lapctl env: ``unwrapped.arm`` gives the camera pose).
        sinks: Objects with ``write_step(record)``.
        policy: The policy that acts on this env; its ``last_estimate`` and
            ``last_decision`` are recorded (:func:`policy_readout`).
        clock: Stamps of the steps (:class:`ControlClock` by default).

    The wrapper does not close the sinks.
    """

    def __init__(
        self,
        env: gym.Env[Any, Any],
        sinks: Sequence[StepSink],
        *,
        policy: Any = None,
        clock: ControlClock | None = None,
    ) -> None:
        super().__init__(env)
        sinks = tuple(sinks)
        for sink in sinks:
            if not isinstance(sink, StepSink):
                raise ConfigurationError(f"a sink must have write_step(record), got {sink!r}")
        if clock is not None and not isinstance(clock, ControlClock):
            raise ConfigurationError(f"clock must be a ControlClock, got {clock!r}")
        self.sinks = sinks
        self.policy = policy
        self.clock = clock if clock is not None else ControlClock()
        self._step = -1
        self._pending: tuple[Any, Mapping[str, Any]] | None = None

    def _record(
        self, obs: Any, info: Mapping[str, Any], action: Any = None, readout: bool = False
    ) -> None:
        arm = getattr(self.env.unwrapped, "arm", None)
        q = info.get("q")
        estimate, decision = policy_readout(self.policy) if readout else (None, None)
        rcm = info.get("rcm_error")
        record = StepRecord(
            step=self._step,
            stamp_ns=self.clock.stamp_ns(self._step),
            image=obs,
            q=q,
            world_T_camera=None if arm is None or q is None else arm.camera_pose(q),
            rcm_error_m=None if rcm is None else float(rcm),
            features=info.get("features"),
            in_tolerance=None if "in_tolerance" not in info else bool(info["in_tolerance"]),
            out_of_bounds=None if "out_of_bounds" not in info else bool(info["out_of_bounds"]),
            world_T_instrument=info.get("world_T_instrument"),
            estimate=estimate,
            decision=decision,
            action=None if action is None else _action_value(action),
        )
        for sink in self.sinks:
            sink.write_step(record)

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        """Reset the env; its first observation becomes the next step's record."""
        obs, info = self.env.reset(**kwargs)
        self._step += 1
        self._pending = (obs, info)
        return obs, info

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        """Record the current step (frame, policy readout, ``action``), then step the env."""
        if self._pending is None:
            raise ConfigurationError("call reset() before step()")
        self._record(*self._pending, action=action, readout=True)
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._step += 1
        self._pending = (obs, info)
        if terminated or truncated:
            self._record(obs, info)  # the frame after the last action
            self._pending = None
        return obs, reward, terminated, truncated, info


@dataclass(frozen=True)
class RecordedEpisode:
    """An episode played and recorded by :func:`record_episode`."""

    result: EpisodeResult
    bag: Path
    rrd: Path | None = None


def record_episode(
    env: gym.Env[Any, Any],
    policy: Policy,
    seed: int,
    task: str,
    path: str | Path,
    *,
    image_format: ImageFormat = "raw",
    clock: ControlClock | None = None,
    rerun_path: str | Path | None = None,
    overwrite: bool = False,
    keep_trace: bool = False,
) -> RecordedEpisode:
    """Play one episode of ``policy`` in ``env`` (``run_episode``) and record it as a ROS 2 bag.

    Args:
        env: A lapctl env (its ``unwrapped`` has ``camera`` and ``arm``).
        policy: The controller.
        seed: The episode's seed (as :func:`~lapctl.evaluation.episode.run_episode`).
        task: ``"recover"`` or ``"track"`` (how errors are measured).
        path: The bag folder to write (must not exist unless ``overwrite``).
        image_format: ``"raw"`` (``sensor_msgs/msg/Image``) or ``"png"``
            (``sensor_msgs/msg/CompressedImage``).
        clock: Stamps (:class:`ControlClock` by default).
        rerun_path: Also write a Rerun recording (``.rrd``) of the episode here.
        overwrite: Replace an existing bag (and ``.rrd``).
        keep_trace: As ``run_episode``.

    Returns:
        The episode's measurements and the paths written. The bag and the
        ``.rrd`` appear only when the whole episode has been written.
    """
    from lapctl.evaluation.episode import run_episode
    from lapctl.runtime.bag import BagWriter

    camera, arm = getattr(env.unwrapped, "camera", None), getattr(env.unwrapped, "arm", None)
    writer = BagWriter(path, camera=camera, arm=arm, image_format=image_format, overwrite=overwrite)
    rerun = None
    try:
        if rerun_path is not None:
            from lapctl.runtime.viewer import RerunWriter

            rerun = RerunWriter(rerun_path, arm=arm, camera=camera, overwrite=overwrite)
        sinks: list[Any] = [writer] if rerun is None else [writer, rerun]
        recorder = EpisodeRecorder(env, sinks, policy=policy, clock=clock)
        result = run_episode(recorder, policy, seed, task, keep_trace=keep_trace)
        bag = writer.close()
        rrd = rerun.close() if rerun is not None else None
    except BaseException:
        writer.abort()
        if rerun is not None:
            rerun.abort()
        raise
    return RecordedEpisode(result, bag, rrd)


def same_estimate(a: InstrumentEstimate, b: InstrumentEstimate) -> bool:
    """Whether two estimates are equal in every field (exactly, bit for bit)."""
    return (
        a.found == b.found
        and np.array_equal(a.center, b.center)
        and np.array_equal(a.features, b.features)
        and (a.major, a.minor, a.angle, a.confidence, a.mass)
        == (b.major, b.minor, b.angle, b.confidence, b.mass)
        and (None if a.window is None else tuple(a.window))
        == (None if b.window is None else tuple(b.window))
    )


def same_decision(a: Any, b: Any) -> bool:
    """Whether two :class:`~lapctl.decision.MoveDecision` are equal in every field."""
    return (
        isinstance(a, MoveDecision)
        and isinstance(b, MoveDecision)
        and (a.move, a.violated, a.reason) == (b.move, b.violated, b.reason)
        and np.array_equal(a.error, b.error)
    )


@dataclass(frozen=True)
class ReplayResult:
    """A bag's images run again through a feature source and the decision (:func:`replay_episode`).

    Attributes:
        stamps_ns: The image stamps, in order.
        estimates: The replayed estimate of each image.
        decisions: The replayed decision of each image.
        recorded_estimates: Stamp → recorded estimate (the steps that have one).
        recorded_decisions: Stamp → recorded threshold decision.
        mismatches: Stamps where a recorded estimate or decision differs from the replay.
    """

    stamps_ns: tuple[int, ...]
    estimates: tuple[InstrumentEstimate, ...]
    decisions: tuple[MoveDecision, ...]
    recorded_estimates: Mapping[int, InstrumentEstimate] = field(default_factory=dict)
    recorded_decisions: Mapping[int, MoveDecision] = field(default_factory=dict)
    mismatches: tuple[int, ...] = ()

    @property
    def matches(self) -> bool:
        """Whether every recorded estimate and decision was reproduced exactly."""
        return not self.mismatches


def replay_episode(
    path: str | Path,
    *,
    topic: str | None = None,
    feature_source: FeatureSource | None = None,
    thresholds: Thresholds | None = None,
    decider_factory: Callable[[Thresholds | None], MoveDecider] = MoveDecider,
) -> ReplayResult:
    """Run a bag's images through the tracker and the decision; compare with what was recorded.

    Args:
        path: A bag written by :func:`record_episode` (or any bag with images).
        topic: The image topic (the first image topic by default).
        feature_source: Turns a frame into an estimate; a new
            :class:`~lapctl.policies.ibvs.feature_source.TrackerFeatureSource`
            (the marker tracker, what the gated controller uses) by default.
        thresholds: The decision's thresholds (the defaults when ``None``).
        decider_factory: Builds the hysteresis decider from ``thresholds``.

    Returns:
        The replay, and the stamps where it differs from the recording.

    Raises:
        BagError: When the bag cannot be read (see :class:`lapctl.runtime.bag.BagReader`).
    """
    from lapctl.policies.ibvs.feature_source import feature_source_or_tracker
    from lapctl.runtime.bag import BagReader

    source = feature_source_or_tracker(feature_source)
    source.reset()
    decider = decider_factory(thresholds)
    stamps: list[int] = []
    estimates: list[InstrumentEstimate] = []
    decisions: list[MoveDecision] = []
    with BagReader(path) as reader:
        recorded_est = dict(reader.estimates())
        recorded_dec = {t: d for t, d in reader.decisions() if isinstance(d, MoveDecision)}
        for image in reader.images(topic):
            est = source.read(image.image, {})
            stamps.append(image.stamp_ns)
            estimates.append(est)
            decisions.append(decider.update(est))
    replayed = dict(zip(stamps, zip(estimates, decisions, strict=True), strict=True))
    mismatches = sorted(
        {
            t
            for t, e in recorded_est.items()
            if t not in replayed or not same_estimate(e, replayed[t][0])
        }
        | {
            t
            for t, d in recorded_dec.items()
            if t not in replayed or not same_decision(d, replayed[t][1])
        }
    )
    return ReplayResult(
        tuple(stamps),
        tuple(estimates),
        tuple(decisions),
        recorded_est,
        recorded_dec,
        tuple(mismatches),
    )
