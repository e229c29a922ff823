"""The control loop on a manual clock, with faults injected into its source and its driver.

Every fault ends in the documented hold or stop, no command ever leaves the
joint limits, and nothing reaches the driver after a stop.
"""

from collections.abc import Callable

import numpy as np
import pytest

from lapctl.errors import ActionError, ConfigurationError
from lapctl.kinematics import LaparoscopeArm
from lapctl.runtime import (
    Controller,
    ControlLoop,
    DryRunDriver,
    Frame,
    ManualClock,
    NoFrame,
    Rule,
    SimDriver,
    SimSource,
    Watchdog,
    make_controller,
)
from lapctl.vision.estimate import InstrumentEstimate

ARM = LaparoscopeArm()
HOME = ARM.home()
RATE = 32.0  # a binary period: times on the manual clock add up exactly
PERIOD = 1 / RATE
FOUND = InstrumentEstimate.from_features([0.0, 0.0, 0.15], 32)
LOST = InstrumentEstimate.not_found()


def _image(k):
    return np.random.default_rng(k).integers(0, 256, (32, 32, 3), dtype=np.uint8)


class FaultySource:
    """Frames of noise; ``fault(k)`` says what read ``k`` does instead.

    ``None`` (a fresh frame), ``("delay", s)`` (stamped ``s`` seconds ago),
    ``"drop"``, ``"freeze"`` (the previous image again), ``"black"``, ``"end"``,
    ``("raise", exc)``.
    """

    def __init__(self, clock, fault: Callable[[int], object] = lambda k: None):
        self.clock, self.fault, self.k, self.prev = clock, fault, 0, _image(0)

    def read(self):
        k, f = self.k, self.fault(self.k)
        self.k += 1
        if f == "end":
            return NoFrame.ENDED
        if f == "drop":
            return NoFrame.DROPPED
        if isinstance(f, tuple) and f[0] == "raise":
            raise f[1]
        image = {"freeze": self.prev, "black": np.zeros((32, 32, 3), np.uint8)}.get(f, _image(k))
        self.prev = image
        age = f[1] if isinstance(f, tuple) and f[0] == "delay" else 0.0
        return Frame(image.copy(), self.clock() - age, k)

    def close(self):
        pass


class ScriptedFeatures:
    """A feature source that finds the instrument while ``found(k)`` says so."""

    def __init__(self, found):
        self.found, self.k = found, 0

    def reset(self):
        self.k = 0

    def read(self, observation, info):
        self.k += 1
        return FOUND if self.found(self.k - 1) else LOST


class ConstantPolicy:
    """Always the same continuous action, through a (scripted) tracker."""

    def __init__(self, action=(0.5, 0.0, 0.3), found=lambda k: True, on_act=None):
        self.action = np.asarray(action, dtype=np.float32)
        self.feature_source = ScriptedFeatures(found)
        self.on_act = on_act
        self.calls = 0

    def reset(self, seed=None):
        self.feature_source.reset()

    def act(self, observation, info):
        assert info["q"].shape == (4,)
        self.feature_source.read(observation, info)
        if self.on_act is not None:
            self.on_act(self.calls)
        self.calls += 1
        return self.action


class SpyDriver(DryRunDriver):
    """A dry-run arm that logs every call; ``fault(name, k)`` may break call ``k``."""

    def __init__(self, clock, q0=HOME, fault=lambda name, k: None):
        super().__init__(q0=q0)
        self.clock, self.fault, self.log, self.reads = clock, fault, [], 0

    def read(self):
        self.reads += 1
        f = self.fault("read", self.reads - 1)
        if f == "nan":
            return np.array([0.0, np.nan, 0.0, 0.05])
        if isinstance(f, tuple) and f[0] == "glitch":  # an encoder glitch: joint5 off by f[1]
            return super().read() + np.array([f[1], 0.0, 0.0, 0.0])
        return super().read()

    def command(self, q_target):
        self.log.append(("command", np.array(q_target)))
        f = self.fault("command", self.commands)
        if isinstance(f, BaseException):
            raise f
        if isinstance(f, float):
            self.clock.advance(f)  # a command that blocks
        super().command(q_target)

    def hold(self):
        self.log.append(("hold", None))
        super().hold()

    def stop(self):
        self.log.append(("stop", None))
        super().stop()

    def after_stop(self):
        names = [name for name, _ in self.log]
        return names[names.index("stop") + 1 :] if "stop" in names else None

    def targets(self):
        return [q for name, q in self.log if name == "command"]


def _loop(source=None, policy=None, driver=None, clock=None, watchdog=None, **kwargs):
    clock = clock or ManualClock()
    source = source or FaultySource(clock)
    driver = driver or SpyDriver(clock)
    controller = Controller(policy or ConstantPolicy(), "continuous")
    loop = ControlLoop(
        source,
        controller,
        driver,
        watchdog=watchdog or Watchdog(ARM),
        rate_hz=RATE,
        clock=clock,
        sleep=clock.sleep,
        **kwargs,
    )
    return loop, driver, clock


def _within_limits(driver):
    return all(np.all(q >= ARM.lower) and np.all(q <= ARM.upper) for q in driver.targets())


def _kinds(result):
    return [(e.kind, e.rule) for e in result.events]


def test_nominal_run_commands_every_cycle_on_time():
    loop, driver, clock = _loop()
    r = loop.run(max_cycles=10)
    assert (r.cycles, r.frames, r.commands, r.holds, r.deadline_misses) == (10, 10, 10, 0, 0)
    assert r.end == "cycles" and not r.stopped and _kinds(r) == [("end", None)]
    assert clock() == 10 * PERIOD  # fixed rate, no drift
    assert r.latency().median_ms == 0.0 and len(r.latency_s) == 10
    # the step is scaled to the loop's period: 0.5 of 2 degrees per 0.1 s, for 1/32 s
    first = driver.targets()[0]
    assert first[0] == pytest.approx(HOME[0] + 0.5 * np.deg2rad(2.0) * PERIOD / 0.1)
    assert first[3] == pytest.approx(HOME[3] + 0.3 * 0.010 * PERIOD / 0.1)
    assert driver.log[-1][0] == "hold"  # a normal end leaves the arm holding


def test_duration_bounds_the_run():
    loop, _, clock = _loop()
    r = loop.run(duration_s=0.5)
    assert r.end == "duration" and r.cycles == 16 and clock() == 0.5


def test_delayed_frames_hold_then_resume():
    delay = lambda k: ("delay", 0.2) if 5 <= k < 10 else None  # noqa: E731
    clock = ManualClock()
    loop, driver, _ = _loop(source=FaultySource(clock, delay), clock=clock)
    r = loop.run(max_cycles=15)
    assert _kinds(r) == [("hold", Rule.STALE_FRAME), ("resume", None), ("end", None)]
    hold, resume = r.events[0], r.events[1]
    assert (hold.cycle, resume.cycle) == (5, 10) and "0.200 s old" in hold.reason
    assert r.commands == 10 and r.holds == 5
    assert [n for n, _ in driver.log[5:10]] == ["hold"] * 5


def test_frames_stamped_on_another_clock_are_never_acted_on():
    """A camera stamping wall time (time.time()) against the loop's monotonic clock."""
    clock = ManualClock(100.0)

    class WallClockSource(FaultySource):
        def read(self):
            frame = super().read()
            return Frame(frame.image, frame.stamp + 1.7e9, frame.index)

    loop, driver, _ = _loop(source=WallClockSource(clock), clock=clock)
    r = loop.run(max_cycles=10)
    assert r.commands == 0 and r.latency_s == () and not driver.targets()
    assert _kinds(r)[0] == ("hold", Rule.STALE_FRAME)
    assert "after the loop's clock" in r.events[0].reason


def test_dropped_frames_hold_once_the_last_frame_is_stale():
    drop = lambda k: "drop" if 3 <= k < 13 else None  # noqa: E731
    clock = ManualClock()
    loop, driver, _ = _loop(source=FaultySource(clock, drop), clock=clock)
    r = loop.run(max_cycles=16)
    assert _kinds(r) == [("hold", Rule.STALE_FRAME), ("resume", None), ("end", None)]
    # frame 2 at t=2/32 is older than 0.1 s from cycle 6 (t=6/32: 0.125 s)
    assert r.events[0].cycle == 6 and r.events[1].cycle == 13
    assert r.frames == 6 and r.commands == 6 and r.holds == 10  # a dropped cycle holds, too


def test_a_frozen_camera_holds():
    freeze = lambda k: "freeze" if k >= 4 else None  # noqa: E731
    clock = ManualClock()
    loop, driver, _ = _loop(source=FaultySource(clock, freeze), clock=clock)
    r = loop.run(max_cycles=40)
    assert _kinds(r) == [("hold", Rule.FROZEN_FRAME), ("end", None)]
    # the image of frame 3 (t=3/32) is unchanged for more than 0.5 s from cycle 20 (t=20/32)
    assert r.events[0].cycle == 20
    assert r.commands == 20 and all(n == "hold" for n, _ in driver.log[20:])


def test_black_frames_hold_the_arm_through_the_real_tracker():
    """The IBVS controller's own tracker loses the marker in black frames."""
    clock = ManualClock()
    source = SimSource.from_task("track", "A", image_size=64, max_steps=100, seed=0, clock=clock)
    try:
        sim_frames = [source.read().image]
        driver = SimDriver(source)
        for _ in range(4):
            driver.hold()
            sim_frames.append(source.read().image)
    finally:
        source.close()

    class Footage(FaultySource):
        def read(self):
            k = self.k
            self.k += 1
            image = sim_frames[k] if k < len(sim_frames) else np.zeros((64, 64, 3), np.uint8)
            return Frame(image, self.clock(), k)

    spy = SpyDriver(clock)
    loop = ControlLoop(
        Footage(clock),
        make_controller("ibvs"),
        spy,
        watchdog=Watchdog(ARM),
        rate_hz=RATE,
        clock=clock,
        sleep=clock.sleep,
    )
    r = loop.run(max_cycles=20)
    assert _kinds(r) == [("hold", Rule.TRACKER_LOST), ("end", None)]
    assert "(blank frames)" in r.events[0].reason
    # found in frame 4 (t=4/32); lost for more than 0.25 s from cycle 13 (t=13/32)
    assert r.events[0].cycle == 13 and r.commands == 13
    assert _within_limits(spy)


def test_black_frames_hold_a_controller_without_a_tracker():
    class Blind:
        def reset(self, seed=None):
            pass

        def act(self, observation, info):
            return 6  # hold action of the discrete space

    black = lambda k: "black" if k >= 2 else None  # noqa: E731
    clock = ManualClock()
    loop = ControlLoop(
        FaultySource(clock, black),
        Controller(Blind(), "discrete"),
        SpyDriver(clock),
        rate_hz=RATE,
        clock=clock,
        sleep=clock.sleep,
        watchdog=Watchdog(ARM, frozen_s=None),
    )
    r = loop.run(max_cycles=20)
    assert _kinds(r) == [("hold", Rule.TRACKER_LOST), ("end", None)]


def test_a_lost_tracker_holds_and_resumes_when_found():
    policy = ConstantPolicy(found=lambda k: not 3 <= k < 20)
    loop, driver, _ = _loop(policy=policy)
    r = loop.run(max_cycles=25)
    assert _kinds(r) == [("hold", Rule.TRACKER_LOST), ("resume", None), ("end", None)]
    # last found at frame 2 (t=2/32); lost more than 0.25 s from cycle 11 (t=11/32)
    assert (r.events[0].cycle, r.events[1].cycle) == (11, 20)


def test_repeated_deadline_misses_hold():
    clock = ManualClock()
    slow = lambda k: clock.advance(0.05) if 5 <= k < 12 else None  # noqa: E731
    loop, driver, _ = _loop(policy=ConstantPolicy(on_act=slow), clock=clock)
    r = loop.run(max_cycles=20)
    assert r.deadline_misses == 7
    assert _kinds(r) == [("hold", Rule.DEADLINE), ("resume", None), ("end", None)]
    assert r.events[0].cycle == 8 and "3 cycles in a row" in r.events[0].reason
    assert r.events[1].cycle == 13  # cycle 12 was on time again
    # a late cycle skips the slots already past: every cycle starts on the 1/32 s grid
    assert clock() == pytest.approx(round(clock() * RATE) / RATE)


def test_a_command_that_times_out_stops_the_arm_for_good():
    clock = ManualClock()
    fault = lambda name, k: TimeoutError("no answer from the arm") if k == 4 else None  # noqa: E731
    driver = SpyDriver(clock, fault=fault)
    loop, _, _ = _loop(driver=driver, clock=clock)
    r = loop.run(max_cycles=20)
    assert r.stopped and r.end == "stopped" and r.stop.rule is Rule.DRIVER
    assert "TimeoutError: no answer from the arm" in r.stop.reason
    assert _kinds(r) == [("stop", Rule.DRIVER)]
    assert driver.after_stop() == [] and driver.stopped
    assert r.cycles == 5


def test_a_command_that_blocks_too_long_stops_the_arm():
    clock = ManualClock()
    driver = SpyDriver(clock, fault=lambda name, k: 0.3 if k == 2 else None)
    loop, _, _ = _loop(driver=driver, clock=clock)
    r = loop.run(max_cycles=20)
    assert r.stop.rule is Rule.DRIVER and "took 0.300 s" in r.stop.reason
    assert driver.after_stop() == [] and r.commands == 2  # the late one is not counted as sent


def test_a_nan_reading_stops_before_any_command():
    clock = ManualClock()
    driver = SpyDriver(clock, fault=lambda name, k: "nan" if name == "read" and k == 3 else None)
    loop, _, _ = _loop(driver=driver, clock=clock)
    r = loop.run(max_cycles=20)
    assert r.stop.rule is Rule.JOINT_READING and "nan" in r.stop.reason
    assert r.commands == 3 and driver.after_stop() == []


def test_a_glitched_reading_stops_before_a_command_is_built_on_it():
    # 0.3 rad in one cycle is 18 times what the caps allow (0.5 rad/s for 1/32 s): the arm did
    # not move there, and a target from it would send the arm 0.3 rad away
    clock = ManualClock()
    driver = SpyDriver(
        clock, fault=lambda name, k: ("glitch", 0.3) if name == "read" and k == 4 else None
    )
    loop, _, _ = _loop(driver=driver, clock=clock)
    r = loop.run(max_cycles=20)
    assert r.stop.rule is Rule.JOINT_JUMP and "joint5 reads 0.3" in r.stop.reason
    assert r.commands == 4 and driver.after_stop() == []
    assert all(abs(q[0] - HOME[0]) < 0.1 for q in driver.targets())  # none near the glitch
    # the normal run of the same loop, every step a full commanded move, never trips it
    loop, driver, _ = _loop()
    assert loop.run(max_cycles=20).stop is None and driver.commands == 20


def test_a_target_past_a_joint_limit_stops_and_is_never_sent():
    clock = ManualClock()
    q0 = HOME.copy()
    q0[3] = ARM.upper[3] - 0.004  # 4 mm below the insertion limit
    driver = SpyDriver(clock, q0=q0)
    loop, _, _ = _loop(driver=driver, policy=ConstantPolicy(action=(0, 0, 1.0)), clock=clock)
    r = loop.run(max_cycles=20)
    assert r.stop.rule is Rule.JOINT_LIMIT and "joint8" in r.stop.reason
    assert r.commands == 1  # 3.1 mm per cycle: the second step would pass the limit
    assert _within_limits(driver) and driver.after_stop() == []


def test_a_step_faster_than_the_caps_stops():
    loop, driver, _ = _loop(step_scale=1.0)  # a full 0.1 s step every 1/32 s
    r = loop.run(max_cycles=5)
    assert r.stop.rule is Rule.VELOCITY and "joint5 would move at 0.559 rad/s" in r.stop.reason
    assert r.commands == 0 and driver.targets() == []


def test_an_rcm_error_past_its_bound_stops():
    class Skewed:
        lower, upper = ARM.lower, ARM.upper
        active_joint_names = ARM.active_joint_names

        def rcm_error(self, q):
            return 0.01 if q[0] > 0.02 else 0.0

    loop, driver, _ = _loop(watchdog=Watchdog(Skewed()))
    r = loop.run(max_cycles=20)
    assert r.stop.rule is Rule.RCM and "10.00 mm" in r.stop.reason
    assert all(q[0] <= 0.02 for q in driver.targets()) and driver.after_stop() == []


def test_an_invalid_action_stops():
    loop, driver, _ = _loop(policy=ConstantPolicy(action=(2.0, 0.0, 0.0)))
    r = loop.run(max_cycles=5)
    assert r.stop.rule is Rule.CONTROLLER and "ActionError" in r.stop.reason
    assert driver.targets() == []


def test_an_interrupt_stops_the_arm():
    clock = ManualClock()
    driver = SpyDriver(clock, fault=lambda name, k: KeyboardInterrupt() if k == 3 else None)
    loop, _, _ = _loop(driver=driver, clock=clock)
    r = loop.run(max_cycles=10)
    assert r.end == "interrupted" and r.stop.rule is Rule.INTERRUPTED
    assert driver.log[-1][0] == "stop" and driver.after_stop() == []


def test_a_failing_source_stops_the_arm_with_its_rule():
    # before, the exception propagated out of run(): no result, no stop event
    clock = ManualClock()
    boom = lambda k: ("raise", RuntimeError("camera unplugged")) if k == 2 else None  # noqa: E731
    loop, driver, _ = _loop(source=FaultySource(clock, boom), clock=clock)
    r = loop.run(max_cycles=10)
    assert r.end == "stopped" and r.stop.rule is Rule.SOURCE
    assert "source's read() raised RuntimeError: camera unplugged" in r.stop.reason
    assert r.events[-1].kind == "stop" and r.events[-1].rule is Rule.SOURCE
    assert r.frames == 2 and driver.stopped and driver.log[-1][0] == "stop"
    assert driver.after_stop() == []


def test_a_source_that_returns_no_frame_stops_the_arm_with_its_rule():
    clock = ManualClock()
    source = FaultySource(clock)
    read = source.read
    source.read = lambda: "not a frame" if source.k == 1 else read()  # type: ignore[method-assign]
    loop, driver, _ = _loop(source=source, clock=clock)
    r = loop.run(max_cycles=10)
    assert r.stop.rule is Rule.SOURCE and "not a Frame" in r.stop.reason
    assert driver.stopped and driver.after_stop() == []


def test_the_end_of_the_footage_ends_the_loop():
    clock = ManualClock()
    loop, driver, _ = _loop(source=FaultySource(clock, lambda k: "end" if k >= 4 else None))
    r = loop.run()
    assert r.end == "source ended" and r.frames == 4 and r.commands == 4 and not r.stopped


def test_importing_the_runtime_loads_neither_rosbags_nor_rerun():
    import subprocess
    import sys

    code = (
        "import sys, lapctl.runtime, lapctl.runtime.sources, lapctl.runtime.drivers; "
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('rosbags', 'rerun', 'mcap')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_a_frame_is_a_non_empty_image_with_a_real_stamp():
    from lapctl.errors import VisionError

    image = _image(0)
    with pytest.raises(VisionError, match="empty"):
        Frame(np.zeros((0, 0, 3), np.uint8), 0.0, 0)
    with pytest.raises(VisionError, match="empty"):
        Frame(np.zeros((4, 0, 3), np.uint8), 0.0, 0)
    for stamp in (None, "1.0", True, np.nan, np.inf):
        with pytest.raises(VisionError, match="stamp"):
            Frame(image, stamp, 0)
    assert Frame(image, np.float32(1.5), 0).stamp == 1.5


def test_bad_arguments():
    clock = ManualClock()
    source, driver = FaultySource(clock), SpyDriver(clock)
    ctl = Controller(ConstantPolicy(), "continuous")
    with pytest.raises(ConfigurationError):
        ControlLoop(source, ctl, driver, rate_hz=0)
    with pytest.raises(ConfigurationError):
        ControlLoop(object(), ctl, driver)
    with pytest.raises(ConfigurationError):
        ControlLoop(source, ctl, object())
    with pytest.raises(ConfigurationError):
        ControlLoop(source, ConstantPolicy(), driver)
    with pytest.raises(ConfigurationError):
        ControlLoop(source, ctl, driver).run(max_cycles=0)
    with pytest.raises(ConfigurationError):
        Controller(ConstantPolicy(), "joint")
    with pytest.raises(ActionError):
        Controller(ConstantPolicy(), "discrete").action_map.delta(9)


def test_the_simulator_at_10_hz_plays_the_benchmarks_episode():
    """One loop cycle per env step at 10 Hz: the loop reproduces run_episode exactly."""
    from lapctl.evaluation.controllers import build_controller
    from lapctl.evaluation.episode import run_episode
    from lapctl.task import make_env

    policy, mode = build_controller("ibvs", "track", "A")
    env = make_env("track", "A", mode, 64, "curve", max_steps=25)
    try:
        expected = run_episode(env, policy, seed=4, task="track")
        q_expected = env.unwrapped._q.copy()
    finally:
        env.close()
    clock = ManualClock()
    source = SimSource.from_task("track", "A", image_size=64, trajectory="curve", max_steps=25,
                                 seed=4, clock=clock)  # fmt: skip
    try:
        loop = ControlLoop(
            source,
            make_controller("ibvs"),
            SimDriver(source),
            rate_hz=10.0,
            clock=clock,
            sleep=clock.sleep,
        )
        r = loop.run(seed=4)
        info = source.info
    finally:
        source.close()
    assert r.end == "source ended" and r.commands == expected.steps == 25
    np.testing.assert_array_equal(info["q"], q_expected)
    assert info["success"] == expected.success


def _docs_driver_class():
    """The ``VendorArmDriver`` example of docs/concepts/runtime.rst, executed."""
    import re
    import textwrap
    from pathlib import Path

    page = (Path(__file__).resolve().parents[2] / "docs" / "concepts" / "runtime.rst").read_text()
    blocks = re.findall(r"\.\. code-block:: python\n\n((?:   .*\n|\n)+)", page)
    (code,) = [b for b in blocks if "class VendorArmDriver" in b]
    namespace: dict = {}
    exec(textwrap.dedent(code), namespace)
    return namespace["VendorArmDriver"]


class FakeVendorApi:
    """A vendor's arm API as the docs' example assumes it (a test double)."""

    def __init__(self, accept=lambda k: True):
        self.q, self.accept, self.calls = list(HOME), accept, []

    def get_joint_positions(self):
        return list(self.q)

    def move_joints(self, q, timeout):
        self.calls.append("move")
        if not self.accept(len(self.calls) - 1):
            return False
        self.q = list(q)
        return True

    def halt(self):
        self.calls.append("halt")

    def disable_motors(self):
        self.calls.append("disable")


def test_the_docs_driver_example_runs_and_stops():
    from lapctl.runtime import Driver

    VendorArmDriver = _docs_driver_class()
    api = FakeVendorApi(accept=lambda k: k < 3)
    driver = VendorArmDriver(api)
    assert isinstance(driver, Driver)
    clock = ManualClock()
    loop, _, _ = _loop(driver=driver, clock=clock)
    r = loop.run(max_cycles=10)
    assert r.stop.rule is Rule.DRIVER and "DriverError: the arm did not take the target" in (
        r.stop.reason
    )
    assert r.commands == 3 and api.calls == ["move"] * 4 + ["halt", "disable"]
    assert api.q[0] > HOME[0]  # the accepted targets moved the arm


def _random_run(rng, fast):
    """80 cycles with seeded random faults in the source, the controller and the driver."""
    clock = ManualClock()
    kinds = np.array([None, "drop", "freeze", "black", ("delay", 0.3)], dtype=object)
    source_faults = rng.choice(kinds, size=80, p=[0.7, 0.1, 0.08, 0.07, 0.05])
    command_faults = rng.choice(
        np.array([None, TimeoutError("late"), 0.2], dtype=object), size=80, p=[0.98, 0.01, 0.01]
    )
    nan_reads = rng.random(80) < 0.01
    actions = rng.uniform(-1.0, 1.0, (80, 3)).astype(np.float32)
    actions[rng.random(80) < 0.01, 0] = 1.5  # now and then an invalid action
    q0 = rng.uniform(ARM.lower, ARM.upper)
    q0[2] = 0.0

    class Wild(ConstantPolicy):
        def act(self, observation, info):
            super().act(observation, info)
            return actions[self.calls - 1]

    def driver_fault(name, k):
        if name == "read":
            return "nan" if nan_reads[k % 80] else None
        return command_faults[k % 80]

    driver = SpyDriver(clock, q0=q0, fault=driver_fault)
    loop, _, _ = _loop(
        source=FaultySource(clock, lambda k: source_faults[k % 80]),
        policy=Wild(found=lambda k: rng.random() < 0.9),
        driver=driver,
        clock=clock,
        # faster than the caps allow, at times
        step_scale=PERIOD / 0.1 * (1.6 if fast else 1.0),
    )
    return loop.run(max_cycles=80), driver, q0


def test_random_faults_never_give_a_command_outside_the_limits():
    """40 seeded runs: every command inside the limits and the caps, every stop final."""
    from lapctl.runtime.watchdog import HOLD_RULES

    rng = np.random.default_rng(25)
    caps = Watchdog(ARM).velocity_caps
    stops = set()
    for run in range(40):
        r, driver, q_prev = _random_run(rng, fast=run % 2 == 1)
        for name, q in driver.log:
            if name == "command":
                assert np.all(q >= ARM.lower) and np.all(q <= ARM.upper)
                assert np.all(np.abs(q - q_prev) / PERIOD <= caps + 1e-12)
                q_prev = q
        assert all(e.rule in HOLD_RULES for e in r.events if e.kind == "hold")
        if r.stopped:
            assert r.stop.rule not in HOLD_RULES and driver.after_stop() == []
            stops.add(r.stop.rule)
    # the runs reach the stop rules
    assert {
        Rule.JOINT_LIMIT,
        Rule.VELOCITY,
        Rule.DRIVER,
        Rule.CONTROLLER,
        Rule.JOINT_READING,
    } <= stops
