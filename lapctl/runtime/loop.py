"""The fixed-rate control loop: camera frame in, controller, watchdog, joint target out.

Every cycle (30 Hz by default) :class:`ControlLoop` reads the arm's joints and
a frame, runs the controller on a new frame, asks the
:class:`~lapctl.runtime.watchdog.Watchdog` whether to hold, and sends the
checked joint target (the reading plus the action's joint step, scaled by the
loop's period over the envs' 0.1 s) with ``driver.command`` or else
``driver.hold()``. Time comes from an injectable clock and sleep
(:class:`ManualClock` in tests). See :doc:`/concepts/runtime`.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from lapctl._validation import check_int, check_seed, choice, positive
from lapctl.errors import ConfigurationError, LapctlError
from lapctl.runtime.drivers import Driver
from lapctl.runtime.sources import Frame, NoFrame, Source
from lapctl.runtime.watchdog import Rule, Verdict, Watchdog

__all__ = [
    "ManualClock",
    "Controller",
    "ControlStep",
    "make_controller",
    "LoopEvent",
    "LatencyStats",
    "LoopResult",
    "ControlLoop",
    "DEFAULT_RATE_HZ",
]

_log = logging.getLogger(__name__)
_log.addHandler(logging.NullHandler())  # events reach the log only where an application sets one up

#: The loop's default rate (Hz).
DEFAULT_RATE_HZ = 30.0


class ManualClock:
    """A monotonic clock that moves only when told: ``sleep`` and ``advance`` move it.

    Pass it as the loop's ``clock`` and its :meth:`sleep` as the loop's ``sleep``.

    >>> clock = ManualClock()
    >>> clock.sleep(0.25); clock.advance(0.5); clock()
    0.75
    """

    def __init__(self, start: float = 0.0) -> None:
        self.now = float(start)

    def __call__(self) -> float:
        """The time now (s)."""
        return self.now

    def advance(self, seconds: float) -> None:
        """Move the time on by ``seconds`` (>= 0)."""
        if not seconds >= 0:
            raise ConfigurationError(f"a clock cannot go back, got {seconds!r} s")
        self.now += float(seconds)

    def sleep(self, seconds: float) -> None:
        """Sleep: move the time on by ``seconds`` (a negative sleep returns at once)."""
        if seconds > 0:
            self.now += float(seconds)


class ControlStep(NamedTuple):
    """One decision of a :class:`Controller`.

    Fields:
        action: The policy's action (an int, or a (3,) array).
        delta: Its joint step (4,) per 0.1 s control period (rad, rad, rad, m).
        found: Whether the controller's tracker found the instrument; ``None``
            for a controller without a tracker.
    """

    action: Any
    delta: np.ndarray
    found: bool | None


class _SeenFeatureSource:
    """A feature source that remembers whether its last reading found the instrument."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.found: bool | None = None

    def reset(self) -> None:
        self.inner.reset()
        self.found = None

    def read(self, observation: np.ndarray, info: Mapping[str, Any]) -> Any:
        estimate = self.inner.read(observation, info)
        self.found = bool(estimate.found)
        return estimate


class Controller:
    """A policy, and how its action becomes a joint step (the envs' action maps).

    The policy gets the frame's image and an ``info`` holding ``q`` (the
    driver's reading), the task spec's ``target_features`` and ``tolerance``,
    and for a simulated frame the env's ``info``. A policy's
    ``feature_source`` (IBVS, gated) is wrapped to report whether it found the
    instrument, for the watchdog's ``tracker-lost`` rule.

    Args:
        policy: Any :class:`lapctl.policies.Policy`.
        action_mode: ``"discrete"`` (the paper's six actions and hold) or
            ``"continuous"`` (``Box(-1, 1, (3,))``).

    Raises:
        ConfigurationError: For an object that is not a policy, or an unknown mode.
    """

    def __init__(self, policy: Any, action_mode: str) -> None:
        from lapctl.policies.base import Policy
        from lapctl.sim.action_maps import ContinuousActionMap, DiscreteActionMap
        from lapctl.task import ACTION_MODES, TaskSpec

        if not isinstance(policy, Policy):
            raise ConfigurationError(f"policy must have reset() and act(), got {policy!r:.60}")
        choice(action_mode, ACTION_MODES, "action_mode")
        self.policy = policy
        self.action_mode = action_mode
        self.action_map: DiscreteActionMap | ContinuousActionMap = (
            DiscreteActionMap(with_hold=True)
            if action_mode == "discrete"
            else ContinuousActionMap()
        )
        spec = TaskSpec()
        self._target, self._tolerance = spec.target, spec.tolerance
        self._seen: _SeenFeatureSource | None = None
        source = getattr(policy, "feature_source", None)
        if source is not None and callable(getattr(source, "read", None)):
            self._seen = _SeenFeatureSource(source)
            setattr(policy, "feature_source", self._seen)  # noqa: B010 (a Policy may lack it)

    def reset(self, seed: int | None = None) -> None:
        """Reset the policy (and its tracker)."""
        self.policy.reset(seed=seed)

    def step(self, frame: Frame, q: np.ndarray) -> ControlStep:
        """The policy's action on ``frame`` at joint reading ``q``, and its joint step.

        Raises:
            LapctlError: What the policy raises; an ActionError for an action
                outside the action space.
        """
        info: dict[str, Any] = {} if frame.truth is None else dict(frame.truth)
        info["q"] = q.copy()
        info.setdefault("target_features", self._target)
        info.setdefault("tolerance", self._tolerance)
        if self._seen is not None:
            self._seen.found = None
        action = self.policy.act(frame.image, info)
        delta = np.asarray(self.action_map.delta(action), dtype=float)
        return ControlStep(action, delta, None if self._seen is None else self._seen.found)


def make_controller(
    name: str, *, scenario: str = "A", dqn_model: str | None = None, seed: int = 0
) -> Controller:
    """The controller ``name`` of :data:`lapctl.evaluation.controllers.CONTROLLERS`.

    Built as the benchmark builds it for the tracking task
    (:func:`~lapctl.evaluation.controllers.build_controller`): discrete
    controllers have the hold action. ``scenario="C"`` tracks the
    instrument's tip instead of a marker.

    Raises:
        ConfigurationError: For an unknown controller.
    """
    from lapctl.evaluation.controllers import build_controller

    policy, mode = build_controller(name, "track", scenario, dqn_model=dqn_model, seed=seed)
    return Controller(policy, mode)


@dataclass(frozen=True)
class LoopEvent:
    """A hold, resume, stop or end of the loop.

    Attributes:
        kind: ``"hold"``, ``"resume"``, ``"stop"`` or ``"end"``.
        cycle: The cycle (from 0) it happened in.
        time_s: Time since the loop started (s).
        rule: The watchdog's rule (``None`` for a resume or an end).
        reason: Why, in words.
    """

    kind: str
    cycle: int
    time_s: float
    rule: Rule | None
    reason: str

    def __str__(self) -> str:
        rule = f" [{self.rule.value}]" if self.rule is not None else ""
        return f"{self.time_s:8.3f} s  cycle {self.cycle:5d}  {self.kind}{rule}: {self.reason}"


class LatencyStats(NamedTuple):
    """Capture-to-command latency over a run (ms); NaN without commands."""

    commands: int
    median_ms: float
    p99_ms: float
    max_ms: float


def _ms_stats(values: tuple[float, ...]) -> LatencyStats:
    if not values:
        nan = float("nan")
        return LatencyStats(0, nan, nan, nan)
    a = 1e3 * np.asarray(values, dtype=float)
    return LatencyStats(len(a), float(np.median(a)), float(np.percentile(a, 99)), float(np.max(a)))


@dataclass(frozen=True)
class LoopResult:
    """What a run of :class:`ControlLoop` did.

    Attributes:
        rate_hz: The loop's rate.
        cycles: Cycles run (a read that finds the end of the footage is not one).
        frames: New frames read.
        commands: Targets sent with ``driver.command``.
        holds: Cycles that sent ``driver.hold`` (held by the watchdog or without a new frame).
        deadline_misses: Cycles that finished after their deadline.
        latency_s: Capture-to-command time of each command (s): from the
            frame's stamp to the moment its target was sent.
        controller_s: Time of the controller on each frame (s).
        overhead_s: Each cycle's time outside the source, the controller and
            the driver (s): the loop's own cost (watchdog, bookkeeping).
        events: The holds, resumes, the stop and the end, in order.
        stop: The verdict that stopped the arm, or ``None``.
        end: Why the loop ended: ``"cycles"``, ``"duration"``, ``"source ended"``,
            ``"stopped"`` or ``"interrupted"``.
    """

    rate_hz: float
    cycles: int
    frames: int
    commands: int
    holds: int
    deadline_misses: int
    latency_s: tuple[float, ...]
    controller_s: tuple[float, ...]
    overhead_s: tuple[float, ...]
    events: tuple[LoopEvent, ...]
    stop: Verdict | None
    end: str

    @property
    def stopped(self) -> bool:
        """Whether the arm was stopped (by the watchdog, a failure or an interrupt)."""
        return self.stop is not None

    def latency(self) -> LatencyStats:
        """Median, 99th percentile and largest capture-to-command latency (ms)."""
        return _ms_stats(self.latency_s)

    def holds_by_rule(self) -> dict[str, int]:
        """How many hold events each rule caused."""
        out: dict[str, int] = {}
        for e in self.events:
            if e.kind == "hold" and e.rule is not None:
                out[e.rule.value] = out.get(e.rule.value, 0) + 1
        return out


class _Stop(Exception):
    """Internal: a cycle ends the loop with a stop verdict."""

    def __init__(self, verdict: Verdict) -> None:
        super().__init__(verdict.reason)
        self.verdict = verdict


def _failure(what: str, exc: BaseException) -> str:
    text = str(exc).strip()
    return f"{what} raised {type(exc).__name__}" + (f": {text}" if text else "")


class ControlLoop:
    """Read a frame, run the controller, check, command; at a fixed rate.

    Args:
        source: Where the frames come from (:class:`~lapctl.runtime.sources.Source`).
        controller: The :class:`Controller`.
        driver: The arm (:class:`~lapctl.runtime.drivers.Driver`).
        watchdog: The safety rules; a :class:`~lapctl.runtime.watchdog.Watchdog`
            with its default bounds when ``None``.
        rate_hz: Cycles per second; default 30.
        step_scale: Factor on the controller's joint steps; ``None`` for the
            loop's period over the envs' 0.1 s control period (see the module
            docstring).
        clock: Monotonic clock (s); ``time.monotonic`` by default.
        sleep: Sleeps for the given seconds; ``time.sleep`` by default.

    Raises:
        ConfigurationError: For a bad rate or step scale, or arguments of the wrong kind.
    """

    def __init__(
        self,
        source: Source,
        controller: Controller,
        driver: Driver,
        *,
        watchdog: Watchdog | None = None,
        rate_hz: float = DEFAULT_RATE_HZ,
        step_scale: float | None = None,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if not isinstance(source, Source):
            raise ConfigurationError(f"source must have read() and close(), got {source!r:.60}")
        if not isinstance(driver, Driver):
            raise ConfigurationError(
                f"driver must have read(), command(), hold() and stop(), got {driver!r:.60}"
            )
        if not isinstance(controller, Controller):
            raise ConfigurationError(f"controller must be a Controller, got {controller!r:.60}")
        if not (callable(clock) and callable(sleep)):
            raise ConfigurationError("clock and sleep must be callables")
        self.rate_hz = positive(rate_hz, "rate_hz")
        self.period_s = 1.0 / self.rate_hz
        if step_scale is None:
            from lapctl.task import CONTROL_PERIOD_S

            step_scale = self.period_s / CONTROL_PERIOD_S
        self.step_scale = positive(step_scale, "step_scale")
        self.source = source
        self.controller = controller
        self.driver = driver
        self.watchdog = watchdog if watchdog is not None else Watchdog()
        self.clock = clock
        self.sleep = sleep

    def run(
        self,
        *,
        max_cycles: int | None = None,
        duration_s: float | None = None,
        seed: int | None = 0,
    ) -> LoopResult:
        """Run until ``max_cycles``, ``duration_s``, the source's end or a stop.

        The controller is reset with ``seed`` (its own stream,
        :func:`lapctl.evaluation.episode.policy_seed`). A normal end sends one
        last ``hold()``. An interrupt (``KeyboardInterrupt``) stops the arm
        and ends the run (``end == "interrupted"``). A source's ``read()`` that
        raises stops the arm (``Rule.SOURCE``), as a driver's failure does
        (``Rule.DRIVER``); any other exception (a controller's own bug) stops the
        arm and propagates.

        Raises:
            ConfigurationError: For a bad ``max_cycles``, ``duration_s`` or ``seed``.
        """
        if max_cycles is not None:
            max_cycles = check_int(max_cycles, "max_cycles", 1)
        if duration_s is not None:
            duration_s = positive(duration_s, "duration_s")
        seed = check_seed(seed)
        from lapctl.evaluation.episode import policy_seed

        self.controller.reset(seed=None if seed is None else policy_seed(seed))
        self.watchdog.reset()
        return _Run(self).go(max_cycles, duration_s)


class _Run:
    """The state of one run of a :class:`ControlLoop`."""

    def __init__(self, loop: ControlLoop) -> None:
        self.loop = loop
        self.clock = loop.clock
        self.t0 = loop.clock()
        self.cycle = 0  # the current cycle, from 0
        self.started = 0
        self.frames = self.commands = self.holds = self.misses = 0
        self.latency: list[float] = []
        self.controller_s: list[float] = []
        self.overhead_s: list[float] = []
        self.events: list[LoopEvent] = []
        self.holding: Verdict | None = None
        self._outside = 0.0  # this cycle's time in the source, controller and driver

    def event(self, kind: str, rule: Rule | None, reason: str) -> None:
        e = LoopEvent(kind, self.cycle, self.clock() - self.t0, rule, reason)
        self.events.append(e)
        if kind in ("hold", "stop"):
            _log.warning("%s", e)
        else:
            _log.info("%s", e)

    def timed(self, fn: Callable[..., Any], *args: Any) -> Any:
        t = self.clock()
        try:
            return fn(*args)
        finally:
            self._outside += self.clock() - t

    def driver_call(self, what: str, fn: Callable[..., Any], *args: Any) -> Any:
        try:
            return self.timed(fn, *args)
        except Exception as exc:  # any failure of the robot's API stops the arm
            raise _Stop(Verdict(Rule.DRIVER, _failure(f"the driver's {what}()", exc))) from exc

    def go(self, max_cycles: int | None, duration_s: float | None) -> LoopResult:
        loop = self.loop
        period = loop.period_s
        slot = self.t0
        stop: Verdict | None = None
        end = ""
        try:
            while True:
                if max_cycles is not None and self.cycle >= max_cycles:
                    end = "cycles"
                    break
                if duration_s is not None and self.clock() - self.t0 >= duration_s:
                    end = "duration"
                    break
                start = self.clock()
                self.started += 1
                self._outside = 0.0
                deadline = slot + period
                try:
                    ended = self.one_cycle()
                except _Stop as s:
                    stop, end = s.verdict, "stopped"
                    break
                t_end = self.clock()
                self.overhead_s.append(max(0.0, t_end - start - self._outside))
                if ended:
                    self.started -= 1  # the read that found the end is no cycle
                    end = "source ended"
                    break
                missed = t_end > deadline
                self.misses += int(missed)
                loop.watchdog.observe_deadline(missed)
                self.cycle += 1
                slot = deadline
                if missed:  # skip the slots already past
                    slot = self.t0 + (math.floor((t_end - self.t0) / period) + 1) * period
                loop.sleep(slot - t_end)
            if stop is None:
                try:
                    self.driver_call("hold", loop.driver.hold)
                except _Stop as s:
                    stop, end = s.verdict, "stopped"
        except KeyboardInterrupt:
            stop, end = (
                Verdict(Rule.INTERRUPTED, "the operator interrupted the loop"),
                "interrupted",
            )
        except BaseException:
            self.stop_driver()
            raise
        if stop is not None:
            self.event("stop", stop.rule, stop.reason)
            failed = self.stop_driver()
            if failed:
                self.event("stop", Rule.DRIVER, failed)
        else:
            self.event(
                "end",
                None,
                {
                    "cycles": f"{self.cycle} cycles run",
                    "duration": f"{duration_s} s run",
                    "source ended": "the source has no more frames",
                }[end],
            )
        return LoopResult(
            rate_hz=loop.rate_hz,
            cycles=self.started,
            frames=self.frames,
            commands=self.commands,
            holds=self.holds,
            deadline_misses=self.misses,
            latency_s=tuple(self.latency),
            controller_s=tuple(self.controller_s),
            overhead_s=tuple(self.overhead_s),
            events=tuple(self.events),
            stop=stop,
            end=end,
        )

    def stop_driver(self) -> str:
        """Call the driver's stop(); the failure in words, or ``""``."""
        try:
            self.loop.driver.stop()
        except Exception as exc:
            return _failure("the driver's stop()", exc)
        return ""

    def one_cycle(self) -> bool:
        """One cycle; ``True`` when the source has ended. Raises :class:`_Stop`."""
        loop, dog = self.loop, self.loop.watchdog
        raw = self.driver_call("read", loop.driver.read)
        bad = dog.check_reading(raw, self.clock(), loop.period_s)
        if bad is not None:
            raise _Stop(bad)
        q = np.array(raw, dtype=float)
        try:
            got = self.timed(loop.source.read)
        except Exception as exc:  # a camera that fails stops the arm, as a failed driver does
            raise _Stop(Verdict(Rule.SOURCE, _failure("the source's read()", exc))) from exc
        if got is NoFrame.ENDED:
            return True
        step: ControlStep | None = None
        if isinstance(got, Frame):
            self.frames += 1
            dog.observe_frame(got)
            t = self.clock()
            try:
                step = loop.controller.step(got, q)
            except LapctlError as exc:
                raise _Stop(Verdict(Rule.CONTROLLER, _failure("the controller", exc))) from exc
            finally:
                spent = self.clock() - t
                self._outside += spent
            self.controller_s.append(spent)
            dog.observe_estimate(step.found, got.stamp)
        elif got is not NoFrame.DROPPED:
            raise _Stop(
                Verdict(Rule.SOURCE, f"the source's read() returned {got!r:.60}, not a Frame")
            )
        verdict = dog.hold_verdict(self.clock())
        if verdict is None and step is not None and isinstance(got, Frame):
            target = q + loop.step_scale * step.delta
            bad = dog.check_command(target, q, loop.period_s)
            if bad is not None:
                raise _Stop(bad)
            sent = self.clock()
            self.driver_call("command", loop.driver.command, target)
            slow = dog.check_command_time(self.clock() - sent)
            if slow is not None:
                raise _Stop(slow)
            self.latency.append(sent - got.stamp)
            self.commands += 1
            if self.holding is not None:
                self.event("resume", None, f"{self.holding.rule.value} cleared")
                self.holding = None
            return False
        if verdict is not None and (self.holding is None or self.holding.rule != verdict.rule):
            self.event("hold", verdict.rule, verdict.reason)
        if verdict is not None:
            self.holding = verdict
        self.driver_call("hold", loop.driver.hold)
        self.holds += 1
        return False
