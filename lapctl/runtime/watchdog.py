"""The control loop's watchdog: when to hold the arm, and when to stop it for good.

The watchdog holds no I/O; :class:`~lapctl.runtime.loop.ControlLoop` tells it
what happened (frames, tracker results, deadlines) and asks it before every
command. A hold (:data:`HOLD_RULES`) keeps the arm in place until its rule no
longer applies; every other :class:`Rule` stops the arm for good. The rules and
their default bounds are tabled in :doc:`/concepts/runtime`.

Example:
    >>> import numpy as np
    >>> from lapctl.kinematics import LaparoscopeArm
    >>> dog = Watchdog(LaparoscopeArm())
    >>> dog.check_command([0.0, 0.0, 0.0, 0.25], [0.0, 0.0, 0.0, 0.05], 1 / 30).rule
    <Rule.JOINT_LIMIT: 'joint-limit'>
    >>> dog.check_reading([0.0, float("nan"), 0.0, 0.05]).reason
    'the joint reading is not finite: [0.0, nan, 0.0, 0.05]'
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike

from lapctl._validation import (
    as_finite_vector,
    as_real_array,
    check_int,
    finite,
    is_number,
    positive,
)
from lapctl.errors import ConfigurationError
from lapctl.runtime.sources import Frame

__all__ = [
    "Rule",
    "Verdict",
    "HOLD_RULES",
    "ArmModel",
    "Watchdog",
    "DEFAULT_VELOCITY_CAPS",
    "JOINT_UNITS",
]

#: Units of the active joints (joint5, joint6, joint7: revolute; joint8: insertion).
JOINT_UNITS: tuple[str, ...] = ("rad", "rad", "rad", "m")
#: Default velocity caps of joints 5–8 (rad/s, rad/s, rad/s, m/s): about 1.4 times the
#: fastest step of the lapctl controllers (2° or 10 mm per 0.1 s).
DEFAULT_VELOCITY_CAPS: tuple[float, ...] = (0.5, 0.5, 0.5, 0.15)
_LIMIT_SLACK = 1e-9


def _grid(image: np.ndarray, samples: int) -> np.ndarray:
    """About ``samples`` x ``samples`` pixels of ``image``, evenly spaced."""
    step = max(1, min(image.shape[0], image.shape[1]) // samples)
    return image[::step, ::step]


class Rule(str, enum.Enum):
    """Why the watchdog held or stopped the arm (the ``rule`` of a :class:`Verdict`)."""

    STALE_FRAME = "stale-frame"
    FROZEN_FRAME = "frozen-frame"
    DEADLINE = "deadline"
    TRACKER_LOST = "tracker-lost"
    JOINT_READING = "joint-reading"
    JOINT_JUMP = "joint-jump"
    JOINT_LIMIT = "joint-limit"
    VELOCITY = "velocity"
    RCM = "rcm"
    DRIVER = "driver"
    SOURCE = "source"
    CONTROLLER = "controller"
    INTERRUPTED = "interrupted"


#: The rules that hold the arm; every other rule stops it.
HOLD_RULES = frozenset({Rule.STALE_FRAME, Rule.FROZEN_FRAME, Rule.DEADLINE, Rule.TRACKER_LOST})


@dataclass(frozen=True)
class Verdict:
    """A rule that applies, and why, in words.

    Attributes:
        rule: The rule.
        reason: What was measured against which bound.
    """

    rule: Rule
    reason: str

    @property
    def stops(self) -> bool:
        """Whether this verdict stops the arm (otherwise it holds it)."""
        return self.rule not in HOLD_RULES


class ArmModel(Protocol):
    """What the watchdog reads of the arm (:class:`lapctl.kinematics.LaparoscopeArm` has it)."""

    @property
    def lower(self) -> np.ndarray:
        """Lower joint limits (4,)."""
        ...

    @property
    def upper(self) -> np.ndarray:
        """Upper joint limits (4,)."""
        ...

    @property
    def active_joint_names(self) -> tuple[str, ...]:
        """Names of the active joints, in the order of ``q``."""
        ...

    def rcm_error(self, q: ArrayLike) -> float:
        """Distance (m) of the trocar point from the scope axis at ``q``."""
        ...


class Watchdog:
    """The safety rules of the control loop (see the module docstring).

    Args:
        arm: The arm's model (joint limits, RCM); :class:`LaparoscopeArm` by default.
        stale_s: Oldest frame the loop acts on (s).
        frozen_s: Longest an image may stay unchanged (s); ``None``: no such hold.
        lost_s: Longest the instrument may stay lost before the arm is held (s).
        miss_limit: Missed deadlines in a row that hold the arm.
        velocity_caps: Largest joint speeds (4,), rad/s for joints 5–7, m/s for joint 8.
        rcm_error_m: Largest RCM error of a target (m).
        command_timeout_s: Longest a driver's ``command()`` may take (s).
        jump_factor: A reading may have moved from the one before it by at most
            this times the velocity cap times the time between them (at least
            one period); a larger move (a glitched encoder, an arm moved by
            hand) stops the arm. ``None``: no such check.
        blank_contrast: A frame each of whose channels spans at most this
            many levels (on a grid of about 32 x 32 pixels) has no content.

    Raises:
        ConfigurationError: For a bound that is not a positive number.
    """

    def __init__(
        self,
        arm: ArmModel | None = None,
        *,
        stale_s: float = 0.1,
        frozen_s: float | None = 0.5,
        lost_s: float = 0.25,
        miss_limit: int = 3,
        velocity_caps: ArrayLike = DEFAULT_VELOCITY_CAPS,
        rcm_error_m: float = 0.002,
        command_timeout_s: float = 0.1,
        blank_contrast: int = 8,
        jump_factor: float | None = 2.0,
    ) -> None:
        if arm is None:
            from lapctl.kinematics import LaparoscopeArm

            arm = LaparoscopeArm()
        self.arm = arm
        self.stale_s = positive(stale_s, "stale_s")
        self.frozen_s = None if frozen_s is None else positive(frozen_s, "frozen_s")
        self.lost_s = positive(lost_s, "lost_s")
        self.miss_limit = check_int(miss_limit, "miss_limit", 1)
        self.velocity_caps = as_finite_vector(velocity_caps, 4, "velocity_caps")
        if np.any(self.velocity_caps <= 0):
            raise ConfigurationError(
                f"velocity_caps must be > 0, got {self.velocity_caps.tolist()}"
            )
        self.rcm_error_m = positive(rcm_error_m, "rcm_error_m")
        self.command_timeout_s = positive(command_timeout_s, "command_timeout_s")
        if not (is_number(blank_contrast) and 0 <= blank_contrast < 255):
            raise ConfigurationError(f"blank_contrast must be in [0, 255), got {blank_contrast!r}")
        self.blank_contrast = float(finite(blank_contrast, "blank_contrast"))
        self.jump_factor = None if jump_factor is None else positive(jump_factor, "jump_factor")
        self._lower = np.asarray(arm.lower, dtype=float)
        self._upper = np.asarray(arm.upper, dtype=float)
        self._names = tuple(arm.active_joint_names)
        self.reset()

    def reset(self) -> None:
        """Forget every frame, estimate and deadline seen."""
        self._last_stamp: float | None = None
        self._last_image: np.ndarray | None = None
        self._content_since: float | None = None
        self._blank = False
        self._seen_since: float | None = None  # last time the instrument was seen
        self._lost_blank = False
        self._misses = 0
        self._last_reading: np.ndarray | None = None
        self._last_read_at = 0.0

    # -- what happened ------------------------------------------------------------------------

    def is_blank(self, image: np.ndarray) -> bool:
        """Whether ``image`` has no content: black, white or one flat colour.

        Each channel's values, on a grid of about 32 x 32 pixels, span at
        most ``blank_contrast`` levels.
        """
        sample = np.ascontiguousarray(_grid(image, 32)).reshape(-1, image.shape[2])
        return bool(np.all(np.ptp(sample, axis=0) <= self.blank_contrast))

    def observe_frame(self, frame: Frame) -> None:
        """A new frame arrived (its age, whether its image changed, whether it is blank)."""
        image = frame.image
        prev = self._last_image
        same = (
            prev is not None
            and prev.shape == image.shape
            and np.array_equal(_grid(prev, 16), _grid(image, 16))  # a cheap test first
            and np.array_equal(prev, image)
        )
        if not same or self._content_since is None:
            self._content_since = frame.stamp
        self._last_image = image
        self._last_stamp = frame.stamp
        self._blank = self.is_blank(image)
        if self._seen_since is None:
            self._seen_since = frame.stamp  # the grace of lost_s starts with the first frame

    def observe_estimate(self, found: bool | None, stamp: float) -> None:
        """The controller's tracker found the instrument (``True``), or not; ``None``: no tracker.

        A blank frame counts as not found whatever the tracker says.
        """
        seen = found is not False and not self._blank
        if seen:
            self._seen_since = stamp
            self._lost_blank = False
        elif self._blank:
            self._lost_blank = True

    def observe_deadline(self, missed: bool) -> None:
        """A cycle ended, after its deadline (``missed``) or in time."""
        self._misses = self._misses + 1 if missed else 0

    @property
    def consecutive_misses(self) -> int:
        """Cycles in a row that missed their deadline."""
        return self._misses

    # -- holds --------------------------------------------------------------------------------

    def hold_verdict(self, now: float) -> Verdict | None:
        """The first hold rule that applies at ``now`` (in the table's order), or ``None``."""
        if self._last_stamp is None:
            return Verdict(Rule.STALE_FRAME, "no frame has arrived yet")
        age = now - self._last_stamp
        if age < 0:  # a stamp on another clock (wall time, a camera's own): its age is unknown
            return Verdict(
                Rule.STALE_FRAME,
                f"the newest frame is stamped {-age:.3f} s after the loop's clock: frames must "
                "be stamped on the loop's clock",
            )
        if age > self.stale_s:
            return Verdict(
                Rule.STALE_FRAME,
                f"the newest frame is {age:.3f} s old (bound {self.stale_s:.3f} s)",
            )
        if self.frozen_s is not None and self._content_since is not None:
            still = now - self._content_since
            if still > self.frozen_s:
                return Verdict(
                    Rule.FROZEN_FRAME,
                    f"the image has not changed for {still:.3f} s (bound {self.frozen_s:.3f} s)",
                )
        if self._misses >= self.miss_limit:
            return Verdict(
                Rule.DEADLINE,
                f"{self._misses} cycles in a row missed their deadline (bound {self.miss_limit})",
            )
        if self._seen_since is not None:
            lost = now - self._seen_since
            if lost > self.lost_s:
                why = " (blank frames)" if self._lost_blank else ""
                return Verdict(
                    Rule.TRACKER_LOST,
                    f"the instrument has not been found for {lost:.3f} s{why} "
                    f"(bound {self.lost_s:.3f} s)",
                )
        return None

    # -- stops --------------------------------------------------------------------------------

    def check_reading(
        self, q: Any, now: float | None = None, period_s: float | None = None
    ) -> Verdict | None:
        """A stop verdict when the joint reading ``q`` is not 4 finite numbers.

        Given the loop's clock ``now`` and its ``period_s``, also when ``q`` has
        moved from the last reading faster than the arm can be commanded to
        (``jump_factor``); a reading that passes becomes the last one.
        """
        try:  # real numbers only: no truth value, complex number or string is a position
            arr = as_real_array(q, "the joint reading")  # None: NaN, refused below
        except ConfigurationError:
            return Verdict(Rule.JOINT_READING, f"the joint reading is not numeric: {q!r:.80}")
        if arr.shape != (len(self._names),):
            return Verdict(
                Rule.JOINT_READING,
                f"the joint reading has shape {arr.shape}, not ({len(self._names)},)",
            )
        if not np.all(np.isfinite(arr)):
            return Verdict(Rule.JOINT_READING, f"the joint reading is not finite: {arr.tolist()}")
        if now is None or period_s is None or self.jump_factor is None:
            return None
        prev, dt = self._last_reading, max(float(now) - self._last_read_at, float(period_s))
        if prev is not None:
            bound = self.jump_factor * self.velocity_caps * dt
            moved = np.abs(arr - prev)
            far = np.flatnonzero(moved > bound)
            if far.size:
                k = int(far[0])
                unit = JOINT_UNITS[k]
                return Verdict(
                    Rule.JOINT_JUMP,
                    f"{self._names[k]} reads {moved[k]:.4f} {unit} from its last reading "
                    f"{dt:.3f} s before (bound {bound[k]:.4f} {unit}: {self.jump_factor:g} x "
                    f"its cap {self.velocity_caps[k]:g} {unit}/s)",
                )
        self._last_reading, self._last_read_at = arr, float(now)
        return None

    def check_command(
        self, target: ArrayLike, reading: ArrayLike, period_s: float
    ) -> Verdict | None:
        """A stop verdict when ``target`` breaks a joint limit, a velocity cap or the RCM bound.

        Args:
            target: The joint target (4,).
            reading: The joint reading it starts from (4,).
            period_s: Time the arm has to reach it (the loop's period).
        """
        t = np.asarray(target, dtype=float)
        q = np.asarray(reading, dtype=float)
        if t.shape != q.shape or not np.all(np.isfinite(t)):
            return Verdict(
                Rule.JOINT_LIMIT,
                f"the joint target is not {q.shape[0]} finite numbers: {t.tolist()}",
            )
        out = np.flatnonzero((t < self._lower - _LIMIT_SLACK) | (t > self._upper + _LIMIT_SLACK))
        if out.size:
            i = int(out[0])
            side, limit = ("below its lower", self._lower[i])
            if t[i] > self._upper[i]:
                side, limit = ("above its upper", self._upper[i])
            return Verdict(
                Rule.JOINT_LIMIT,
                f"{self._names[i]} target {t[i]:.4f} {JOINT_UNITS[i]} is {side} limit "
                f"{limit:.4f} {JOINT_UNITS[i]}",
            )
        speed = np.abs(t - q) / period_s
        fast = np.flatnonzero(speed > self.velocity_caps)
        if fast.size:
            k = int(fast[0])
            unit = JOINT_UNITS[k]
            return Verdict(
                Rule.VELOCITY,
                f"{self._names[k]} would move at {speed[k]:.3f} {unit}/s "
                f"(cap {self.velocity_caps[k]:.3f} {unit}/s)",
            )
        rcm = float(self.arm.rcm_error(t))
        if not rcm <= self.rcm_error_m:
            return Verdict(
                Rule.RCM,
                f"the target's RCM error is {1e3 * rcm:.2f} mm (bound {1e3 * self.rcm_error_m:.2f} mm)",
            )
        return None

    def check_command_time(self, elapsed_s: float) -> Verdict | None:
        """A stop verdict when a driver's ``command()`` took longer than ``command_timeout_s``."""
        if elapsed_s > self.command_timeout_s:
            return Verdict(
                Rule.DRIVER,
                f"the driver took {elapsed_s:.3f} s to take a command "
                f"(bound {self.command_timeout_s:.3f} s)",
            )
        return None
