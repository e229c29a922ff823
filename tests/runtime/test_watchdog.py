"""The watchdog's rules, each at its bound: hold (stale, frozen, deadline, lost) and stop."""

import numpy as np
import pytest

from lapctl.errors import ConfigurationError
from lapctl.kinematics import LaparoscopeArm
from lapctl.runtime.sources import Frame
from lapctl.runtime.watchdog import DEFAULT_VELOCITY_CAPS, Rule, Watchdog

ARM = LaparoscopeArm()
HOME = ARM.home()
PERIOD = 1 / 32  # binary fractions: the bounds compare exactly


def _image(seed=0):
    return np.random.default_rng(seed).integers(0, 256, (32, 32, 3), dtype=np.uint8)


def _dog(**kwargs):
    return Watchdog(ARM, **kwargs)


def test_documented_defaults():
    dog = _dog()
    assert (dog.stale_s, dog.frozen_s, dog.lost_s, dog.miss_limit) == (0.1, 0.5, 0.25, 3)
    assert (dog.rcm_error_m, dog.command_timeout_s) == (0.002, 0.1)
    assert dog.velocity_caps.tolist() == list(DEFAULT_VELOCITY_CAPS) == [0.5, 0.5, 0.5, 0.15]


def test_no_frame_yet_holds():
    v = _dog().hold_verdict(0.0)
    assert v.rule is Rule.STALE_FRAME and not v.stops and "no frame" in v.reason


def test_stale_frame_holds_past_its_bound_only():
    dog = _dog(stale_s=0.125)
    dog.observe_frame(Frame(_image(), 1.0, 0))
    dog.observe_estimate(True, 1.0)
    assert dog.hold_verdict(1.125) is None
    v = dog.hold_verdict(1.126)
    assert v.rule is Rule.STALE_FRAME and "0.126 s old" in v.reason and "bound 0.125 s" in v.reason


def test_a_frame_stamped_in_the_future_holds():
    """A stamp on another clock (wall time against the loop's monotonic one) has no age to trust."""
    dog = _dog()
    dog.observe_frame(Frame(_image(), 1.0, 0))
    dog.observe_estimate(True, 1.0)
    assert dog.hold_verdict(1.0) is None
    dog.observe_frame(Frame(_image(1), 1.5, 1))  # read at 1.03 s, stamped 1.5 s
    v = dog.hold_verdict(1.03)
    assert v.rule is Rule.STALE_FRAME and not v.stops
    assert "stamped 0.470 s after the loop's clock" in v.reason
    dog.observe_frame(Frame(_image(2), 1.06, 2))  # a frame on the loop's clock clears it
    assert dog.hold_verdict(1.06) is None


def test_frozen_image_holds_after_its_bound_and_a_new_image_clears_it():
    dog = _dog(frozen_s=0.5)
    img = _image()
    for k in range(20):  # the same image, fresh stamps
        t = k * PERIOD
        dog.observe_frame(Frame(img.copy(), t, k))
        dog.observe_estimate(True, t)
    t = 19 * PERIOD
    v = dog.hold_verdict(t)
    assert v.rule is Rule.FROZEN_FRAME and "has not changed for 0.594 s" in v.reason
    dog.observe_frame(Frame(_image(1), t + PERIOD, 20))
    assert dog.hold_verdict(t + PERIOD) is None


def test_frozen_rule_can_be_switched_off():
    dog = _dog(frozen_s=None)
    img = _image()
    for k in range(40):
        dog.observe_frame(Frame(img, k * PERIOD, k))
        dog.observe_estimate(True, k * PERIOD)
    assert dog.hold_verdict(39 * PERIOD) is None


def test_a_pixel_changed_anywhere_is_a_new_image():
    dog = _dog(frozen_s=0.05)
    img = _image()
    dog.observe_frame(Frame(img, 0.0, 0))
    other = img.copy()
    other[1, 2, 0] ^= 1  # not on the cheap test's grid
    dog.observe_frame(Frame(other, 0.1, 1))
    dog.observe_estimate(True, 0.1)
    assert dog.hold_verdict(0.1) is None


def test_deadline_misses_in_a_row_hold_and_one_on_time_clears():
    dog = _dog(miss_limit=3)
    dog.observe_frame(Frame(_image(), 0.0, 0))
    dog.observe_estimate(True, 0.0)
    for _ in range(2):
        dog.observe_deadline(True)
    assert dog.hold_verdict(0.0) is None
    dog.observe_deadline(True)
    v = dog.hold_verdict(0.0)
    assert v.rule is Rule.DEADLINE and "3 cycles in a row" in v.reason
    dog.observe_deadline(False)
    assert dog.consecutive_misses == 0 and dog.hold_verdict(0.0) is None


def test_lost_instrument_holds_after_its_bound():
    dog = _dog(lost_s=0.25, frozen_s=None, stale_s=1.0)
    for k in range(10):
        t = k * PERIOD
        dog.observe_frame(Frame(_image(k), t, k))
        dog.observe_estimate(k < 2, t)  # found in frames 0 and 1 only
    assert dog.hold_verdict(PERIOD + 0.25) is None
    v = dog.hold_verdict(PERIOD + 0.251)
    assert v.rule is Rule.TRACKER_LOST and "not been found for 0.251 s" in v.reason
    dog.observe_estimate(True, 0.4)
    assert dog.hold_verdict(0.4) is None


def test_blank_frames_count_as_lost_even_without_a_tracker():
    dog = _dog(lost_s=0.1)
    for k in range(6):
        t = k * PERIOD
        image = _image(k) if k == 0 else np.zeros((32, 32, 3), np.uint8)
        dog.observe_frame(Frame(image, t, k))
        dog.observe_estimate(None, t)  # None: a controller without a tracker
    v = dog.hold_verdict(5 * PERIOD)
    assert v.rule is Rule.TRACKER_LOST and "(blank frames)" in v.reason


@pytest.mark.parametrize("colour", [(0, 0, 0), (5, 5, 5), (250, 250, 250), (200, 30, 30)])
def test_flat_images_are_blank(colour):
    dog = _dog()
    flat = np.empty((480, 640, 3), np.uint8)
    flat[:] = colour
    assert dog.is_blank(flat)
    flat[::2, ::2, 1] += 40  # a pattern in one channel
    assert not dog.is_blank(flat)


def test_a_stale_frame_is_reported_before_a_lost_instrument():
    dog = _dog()
    dog.observe_frame(Frame(_image(), 0.0, 0))
    dog.observe_estimate(False, 0.0)
    assert dog.hold_verdict(1.0).rule is Rule.STALE_FRAME


def test_reading_checks():
    dog = _dog()
    assert dog.check_reading(HOME) is None
    assert dog.check_reading([0, 0, np.nan, 0.05]).rule is Rule.JOINT_READING
    assert "shape (3,)" in dog.check_reading([0, 0, 0]).reason
    assert dog.check_reading(["a", "b", "c", "d"]).rule is Rule.JOINT_READING
    v = dog.check_reading(None)
    assert v is not None and v.stops
    # numbers of another kind are not joint positions: no truth value or complex number is read
    # as one, and no string is parsed
    for odd in (
        [True, False, False, True],
        [True, 0.0, 0.0, 0.05],  # numpy would make it floats
        np.array([0, 0, 0, 0.05 + 1e-3j]),
        ["0", "0", "0", "0.05"],
    ):
        v = dog.check_reading(odd)
        assert v is not None and v.rule is Rule.JOINT_READING and "not numeric" in v.reason, odd
    assert dog.check_reading(np.array([0, 0, 0, 0], dtype=np.int32)) is None
    assert dog.check_reading([np.float32(0), 0, 0.0, 0.05]) is None


def test_a_reading_may_move_at_most_jump_factor_times_the_caps():
    dog = _dog()
    period = 0.1
    assert dog.check_reading(HOME, 0.0, period) is None
    step = HOME + np.array([0.099, 0, 0, 0])  # within 2 x 0.5 rad/s x 0.1 s
    assert dog.check_reading(step, 0.1, period) is None
    v = dog.check_reading(step + np.array([0, 0, 0, 0.031]), 0.2, period)  # 2 x 0.15 x 0.1
    assert v.rule is Rule.JOINT_JUMP and v.stops and "joint8 reads 0.0310 m" in v.reason
    # a refused reading does not become the last one: 0.05 m from the reading at 0.1 s (bound
    # 0.06 m over 0.2 s) passes; from the refused one at 0.2 s it would be 0.081 m (bound 0.03)
    assert dog.check_reading(step + np.array([0, 0, 0, -0.05]), 0.3, period) is None
    # a clock running behind counts at least one period
    assert dog.check_reading(step + np.array([0, 0, 0, -0.025]), 0.3, period) is None
    assert dog.check_reading(HOME + np.array([5.0, 0, 0, 0])) is None  # no clock: no check
    dog.reset()  # a new run starts from wherever the arm is
    assert dog.check_reading(HOME + np.array([1.0, 0, 0, 0]), 0.4, period) is None
    off = Watchdog(ARM, jump_factor=None)
    assert off.check_reading(HOME, 0.0, period) is None
    assert off.check_reading(HOME + 1.0, 0.1, period) is None
    with pytest.raises(ConfigurationError, match="jump_factor"):
        Watchdog(ARM, jump_factor=0)


def test_joint_limits_stop_at_the_limit_exactly():
    dog = _dog()
    at = HOME.copy()
    at[3] = ARM.upper[3]
    q = at.copy()
    q[3] -= 0.001
    assert dog.check_command(at, q, PERIOD) is None
    over = at.copy()
    over[3] += 1e-6
    v = dog.check_command(over, q, PERIOD)
    assert v.rule is Rule.JOINT_LIMIT and v.stops
    assert v.reason == "joint8 target 0.2000 m is above its upper limit 0.2000 m"
    under = HOME.copy()
    under[0] = ARM.lower[0] - 1e-6
    assert "below its lower limit" in dog.check_command(under, HOME, 10.0).reason
    assert dog.check_command([np.nan] * 4, HOME, PERIOD).rule is Rule.JOINT_LIMIT


def test_velocity_caps():
    dog = _dog()
    target = HOME.copy()
    target[0] += 0.5 * PERIOD  # exactly the cap
    assert dog.check_command(target, HOME, PERIOD) is None
    target[0] += 1e-6
    v = dog.check_command(target, HOME, PERIOD)
    assert v.rule is Rule.VELOCITY and "joint5 would move at 0.500 rad/s" in v.reason
    t8 = HOME.copy()
    t8[3] += 0.16 * PERIOD
    assert "joint8" in dog.check_command(t8, HOME, PERIOD).reason
    assert "m/s" in dog.check_command(t8, HOME, PERIOD).reason


def test_the_controllers_fastest_step_passes_the_default_caps():
    from lapctl.kinematics import STEP_LIMITS

    dog = _dog()
    for rate in (10.0, 30.0, 100.0):
        period = 1 / rate
        step = STEP_LIMITS * period / 0.1  # the loop's scaling of a full step
        assert dog.check_command(HOME + step, HOME, period) is None


class _SkewedArm:
    """An arm whose RCM error is the insertion depth's distance from 0.05 m (a test double)."""

    lower, upper = ARM.lower, ARM.upper
    active_joint_names = ARM.active_joint_names

    def rcm_error(self, q):
        return abs(float(q[3]) - 0.05)


def test_rcm_bound():
    dog = Watchdog(_SkewedArm(), rcm_error_m=0.002)
    ok = HOME.copy()
    ok[3] = 0.0515
    assert dog.check_command(ok, HOME, PERIOD) is None
    bad = HOME.copy()
    bad[3] = 0.053
    v = dog.check_command(bad, HOME, PERIOD)
    assert v.rule is Rule.RCM and v.reason == "the target's RCM error is 3.00 mm (bound 2.00 mm)"


def test_the_real_arm_keeps_its_rcm():
    dog = _dog()
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.uniform(ARM.lower, ARM.upper)
        assert dog.check_command(q, q, PERIOD) is None


def test_command_time():
    dog = _dog(command_timeout_s=0.1)
    assert dog.check_command_time(0.1) is None
    v = dog.check_command_time(0.2)
    assert v.rule is Rule.DRIVER and "took 0.200 s" in v.reason


@pytest.mark.parametrize(
    "kwargs",
    [
        {"stale_s": 0},
        {"stale_s": float("nan")},
        {"frozen_s": -1},
        {"lost_s": "x"},
        {"miss_limit": 0},
        {"miss_limit": 1.5},
        {"velocity_caps": [1, 1, 1]},
        {"velocity_caps": [1, 1, 1, 0]},
        {"rcm_error_m": 0},
        {"command_timeout_s": float("inf")},
        {"blank_contrast": 300},
    ],
)
def test_bad_bounds_are_refused(kwargs):
    with pytest.raises(ConfigurationError):
        _dog(**kwargs)
