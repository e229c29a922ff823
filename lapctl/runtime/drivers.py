"""Arm drivers: what the control loop sends its joint targets to.

A driver is any object with the four methods of :class:`Driver` (a real
robot's API wraps in one small class, :doc:`/concepts/runtime`); joint vectors
are the arm's active joints (joint5 … joint8; rad, rad, rad, m). Every cycle
the loop calls ``read()`` and then ``command(q)`` or ``hold()``; ``stop()``
once, after which nothing. A driver fails by raising, and the loop stops the arm.
:class:`SimDriver` moves the simulated arm, :class:`DryRunDriver` a virtual
one, :class:`RecordingDriver` writes another driver's readings and commands
to a ROS 2 bag.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

from lapctl._files import WholeOrNothing
from lapctl._validation import as_finite_vector, as_real_array
from lapctl.errors import ConfigurationError, DriverError
from lapctl.runtime.sources import SimSource

__all__ = ["Driver", "SimDriver", "DryRunDriver", "RecordingDriver"]

# joints 5, 6 and 8: the components of the envs' continuous action
_STEPPED = np.array([0, 1, 3])


def _refuse_after_stop(stopped: bool) -> None:
    if stopped:
        raise DriverError("the arm was stopped; it takes no command")


@runtime_checkable
class Driver(Protocol):
    """An arm the control loop commands (joint positions in, joint targets out).

    Every method may block for a short time; a ``command()`` that takes longer
    than the watchdog's ``command_timeout_s`` stops the arm.
    """

    def read(self) -> np.ndarray:
        """The joint positions now (4,), rad for joints 5–7, m for joint 8."""
        ...

    def command(self, q_target: np.ndarray) -> None:
        """Move towards ``q_target`` (4,), to be reached within one cycle of the loop."""
        ...

    def hold(self) -> None:
        """Keep the current position (stop moving; a later ``command`` resumes)."""
        ...

    def stop(self) -> None:
        """Stop now, for good (brakes on, motion disabled); no command follows."""
        ...


class SimDriver:
    """The simulated arm: each command or hold steps the env of a :class:`SimSource`.

    A target becomes the env's continuous action (the step of joints 5, 6 and
    8 over their per-step limits, ±2°, ±2°, ±10 mm); a hold steps the env with
    no motion (the instrument keeps moving). After the episode's end nothing is stepped.

    Args:
        source: The simulator source whose env this driver moves.

    Raises:
        DriverError: (from :meth:`command`) for a target that rolls joint 7,
            steps further than the per-step limits, or comes after :meth:`stop`.
    """

    def __init__(self, source: SimSource) -> None:
        if not isinstance(source, SimSource):
            raise DriverError(f"SimDriver needs a SimSource, got {type(source).__name__}")
        from lapctl.kinematics.actions import STEP_LIMITS

        self.source = source
        self._scale = np.asarray(STEP_LIMITS, dtype=float)[_STEPPED]
        self.stopped = False

    def _check(self) -> bool:
        _refuse_after_stop(self.stopped)
        return not self.source.ended

    def read(self) -> np.ndarray:
        """The simulated joint encoders (the env's ``info["q"]``)."""
        return np.array(self.source.info["q"], dtype=float)

    def command(self, q_target: np.ndarray) -> None:
        """Step the env towards ``q_target``."""
        if not self._check():
            return
        target = as_finite_vector(q_target, 4, "q_target", DriverError)
        delta = target - self.read()
        if abs(delta[2]) > 1e-12:
            raise DriverError("the simulated arm holds joint7 (roll); a target may not change it")
        action = delta[_STEPPED] / self._scale
        if np.any(np.abs(action) > 1.0 + 1e-9):
            raise DriverError(
                "the simulator moves joints 5, 6 and 8 by at most 2°, 2° and 10 mm per step; "
                f"the target asks for {np.round(delta[_STEPPED], 5).tolist()}"
            )
        self.source.step(np.clip(action, -1.0, 1.0).astype(np.float32))

    def hold(self) -> None:
        """Step the env without moving the arm."""
        if self._check():
            self.source.step(np.zeros(3, dtype=np.float32))

    def stop(self) -> None:
        """Refuse every later command."""
        self.stopped = True


class DryRunDriver:
    """A virtual arm that is at every accepted target at once (no robot moves).

    For a dry run on footage: the controller and watchdog run as on a robot; nothing moves.

    Args:
        q0: Starting joint positions (4,); the arm's home when ``None``.
        arm: The arm whose home is the default start (:class:`LaparoscopeArm`).

    Example:
        >>> d = DryRunDriver(q0=[0.0, 0.0, 0.0, 0.05])
        >>> d.command(np.array([0.01, 0.0, 0.0, 0.05])); d.read().tolist()
        [0.01, 0.0, 0.0, 0.05]
    """

    def __init__(self, q0: ArrayLike | None = None, arm: Any = None) -> None:
        if q0 is None:
            if arm is None:
                from lapctl.kinematics import LaparoscopeArm

                arm = LaparoscopeArm()
            q0 = arm.home()
        self._q = as_finite_vector(q0, 4, "q0", DriverError)
        self.stopped = False
        self.commands = 0
        self.holds = 0

    def read(self) -> np.ndarray:
        """The virtual arm's joint positions (a copy)."""
        return self._q.copy()

    def command(self, q_target: np.ndarray) -> None:
        """Be at ``q_target``."""
        _refuse_after_stop(self.stopped)
        self._q = as_finite_vector(q_target, 4, "q_target", DriverError)
        self.commands += 1

    def hold(self) -> None:
        """Stay."""
        _refuse_after_stop(self.stopped)
        self.holds += 1

    def stop(self) -> None:
        """Refuse every later command."""
        self.stopped = True


class RecordingDriver(WholeOrNothing):
    """Another driver, with each cycle's joint reading and command written to a ROS 2 bag.

    ``/joint_states`` gets every finite reading; ``/lapctl/joint_targets`` every
    commanded target, and at a hold the position held: the newer of the last
    reading and the last target sent; stamped by the loop's clock (ns). As a context manager, the bag appears at ``path`` when the
    block ends, and not at all when it ends with an exception.

    Args:
        inner: The driver that moves (or pretends to move) the arm.
        path: The bag folder to create (:class:`lapctl.runtime.bag.BagWriter`).
        arm: The arm whose joint names the messages carry; the
            :class:`LaparoscopeArm` when ``None``.
        clock: The loop's clock.

    Raises:
        BagError: When ``path`` exists or its folder is missing.
        MissingDependencyError: Without ``rosbags``.
    """

    def __init__(
        self,
        inner: Driver,
        path: str | Path,
        *,
        arm: Any = None,
        clock: Callable[[], float] = time.monotonic,
        overwrite: bool = False,
    ) -> None:
        if not isinstance(inner, Driver):
            raise DriverError(f"inner must be a Driver, got {type(inner).__name__}")
        if arm is None:
            from lapctl.kinematics import LaparoscopeArm

            arm = LaparoscopeArm()
        self.inner = inner
        self._clock = clock
        from lapctl.runtime.bag import BagWriter

        self._writer = BagWriter(path, arm=arm, overwrite=overwrite)
        self._last: np.ndarray | None = None
        self.path = Path(path)

    def _ns(self) -> int:
        return max(0, round(self._clock() * 1e9))

    def read(self) -> Any:
        """The inner reading, unchanged: the watchdog judges it; recorded when valid.

        It goes on ``/joint_states`` when it is 4 finite real numbers.
        """
        raw = self.inner.read()
        try:
            q = as_real_array(raw, "the joint reading")
        except ConfigurationError:
            return raw
        if q.shape == (4,) and np.all(np.isfinite(q)):
            self._writer.write_joint_state(self._ns(), q)
            self._last = q.copy()
        return raw

    def command(self, q_target: np.ndarray) -> None:
        """Command the inner driver, then record the target."""
        self.inner.command(q_target)
        self._writer.write_joint_targets(self._ns(), q_target)
        self._last = np.array(q_target, dtype=float)  # where the arm is going: a hold keeps it

    def hold(self) -> None:
        """Hold the inner driver, then record the held position (see the class) as the target."""
        self.inner.hold()
        if self._last is not None:
            self._writer.write_joint_targets(self._ns(), self._last)

    def stop(self) -> None:
        """Stop the inner driver (the bag is finished by :meth:`close`)."""
        self.inner.stop()

    def close(self) -> Path:
        """Finish the bag; returns its folder."""
        return Path(self._writer.close())

    def abort(self) -> None:
        """Drop the bag."""
        self._writer.abort()
