"""ROS 2 bags: round trips, what other readers see, errors, atomic writes, recording and replay."""

from __future__ import annotations

import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from lapctl.camera import CameraIntrinsics
from lapctl.decision import MoveDecision
from lapctl.errors import (
    BagError,
    BagMessageTypeError,
    BagTopicError,
    ConfigurationError,
    ImageEncodingError,
)
from lapctl.runtime import bag as bagmod
from lapctl.runtime.bag import BagReader, BagWriter, is_bag, read_images, typestore
from lapctl.runtime.recording import (
    ControlClock,
    EpisodeRecorder,
    StepRecord,
    record_episode,
    replay_episode,
    same_decision,
    same_estimate,
)
from lapctl.vision.estimate import InstrumentEstimate

pytest.importorskip("rosbags")

SIZE = 64


def _frames(n: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, (SIZE, SIZE, 3), dtype=np.uint8) for _ in range(n)]


class _Arm:
    """What the writer needs of an arm (the real one is tested in the episode tests)."""

    active_joint_names = ("joint5", "joint6", "joint7", "joint8")
    setup_joint_values = {"joint1": 0.3, "joint2": 0.0, "joint3": 0.45, "joint4": 0.0}


def _write_steps(path: Path, image_format: str = "raw", n: int = 3) -> list[StepRecord]:
    frames = _frames(n)
    clock = ControlClock(0.1, start_ns=1_000)
    est = InstrumentEstimate(
        True, np.array([30.5, 20.25]), 12.0, 8.0, 0.3, 0.9, np.array([-0.03, -0.36, 0.1875]),
        (20, 10, 24, 22), 55.5,
    )  # fmt: skip
    dec = MoveDecision(True, ("y",), "start", np.array([-0.03, -0.36, 0.0375]))
    T = np.eye(4)
    T[:3, 3] = (0.01, -0.02, 0.1)
    T[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    records = []
    with BagWriter(
        path, camera=CameraIntrinsics(SIZE, SIZE), arm=_Arm(), image_format=image_format
    ) as w:  # type: ignore[arg-type]
        for k, frame in enumerate(frames):
            r = StepRecord(
                step=k, stamp_ns=clock.stamp_ns(k), image=frame, q=[0.01 * k, -0.02, 0.0, 0.05],
                world_T_camera=T, rcm_error_m=1e-9, features=[0.1, np.inf, 0.2],
                in_tolerance=False, out_of_bounds=True, world_T_instrument=T, estimate=est,
                decision=dec, action=k if image_format == "raw" else np.array([0.5, -1.0, 0.25]),
                joint_targets=[0.0, 0.0, 0.1, 0.06],
            )  # fmt: skip
            w.write_step(r)
            records.append(r)
    return records


@pytest.mark.parametrize("image_format", ["raw", "png"])
def test_round_trip_is_exact(tmp_path: Path, image_format: str) -> None:
    path = tmp_path / "bag"
    written = _write_steps(path, image_format)
    assert is_bag(path) and (path / "metadata.yaml").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bag"]  # no temporary left
    with BagReader(path) as r:
        topic = bagmod.IMAGE_TOPIC if image_format == "raw" else bagmod.COMPRESSED_IMAGE_TOPIC
        assert r.image_topics == (topic,)
        assert r.camera_intrinsics() == CameraIntrinsics(SIZE, SIZE)
        read = list(r.steps(_Arm.active_joint_names))
        joints = next(m.message for m in r.messages(bagmod.JOINT_STATES_TOPIC))
        info = next(m.message for m in r.messages(bagmod.CAMERA_INFO_TOPIC))
    assert list(joints.name) == [f"joint{i}" for i in range(1, 9)]
    assert joints.position[:4].tolist() == [0.3, 0.0, 0.45, 0.0]
    cam = CameraIntrinsics(SIZE, SIZE)
    assert info.distortion_model == "plumb_bob" and info.d.tolist() == [0.0] * 5
    assert info.k.tolist() == [cam.fx, 0, cam.cx, 0, cam.fy, cam.cy, 0, 0, 1]
    assert info.p.tolist() == [cam.fx, 0, cam.cx, 0, 0, cam.fy, cam.cy, 0, 0, 0, 1, 0]
    assert [r.stamp_ns for r in read] == [1_000, 100_001_000, 200_001_000]
    for a, b in zip(written, read, strict=True):
        assert b.image is not None and np.array_equal(a.image, b.image)  # bit-exact
        assert np.array_equal(a.q, b.q) and np.array_equal(a.joint_targets, b.joint_targets)
        assert np.allclose(a.world_T_camera, b.world_T_camera, atol=1e-12)
        assert np.allclose(a.world_T_instrument, b.world_T_instrument, atol=1e-12)
        assert np.array_equal(a.features, b.features)  # inf kept
        assert (b.in_tolerance, b.out_of_bounds, b.rcm_error_m) == (False, True, 1e-9)
        assert b.estimate is not None and same_estimate(a.estimate, b.estimate)
        assert same_decision(a.decision, b.decision)
        assert np.array_equal(np.asarray(a.action), np.asarray(b.action))


def test_lens_distortion_goes_into_camera_info(tmp_path: Path) -> None:
    from lapctl.camera import LensDistortion

    lens = LensDistortion(-0.2, 0.05)
    for name, kwargs in (
        ("given", {"camera": CameraIntrinsics(16, 16), "lens": lens}),
        ("camera's", {"camera": CameraIntrinsics(16, 16, lens=lens)}),
    ):
        with BagWriter(tmp_path / name, **kwargs) as w:
            w.write_image(0, np.zeros((16, 16, 3), np.uint8))
        with BagReader(tmp_path / name) as r:
            info = next(m.message for m in r.messages(bagmod.CAMERA_INFO_TOPIC))
        assert info.d.tolist() == [-0.2, 0.05, 0.0, 0.0, 0.0]
    with pytest.raises(ConfigurationError, match="must be a LensDistortion"):
        BagWriter(tmp_path / "bad", camera=CameraIntrinsics(16, 16), lens=(-0.2, 0.05))  # type: ignore[arg-type]


def test_mcap_ros2_support_decodes_every_topic(tmp_path: Path) -> None:
    mcap_ros2 = pytest.importorskip("mcap_ros2.reader")
    _write_steps(tmp_path / "bag")
    counts: Counter[str] = Counter()
    for m in mcap_ros2.read_ros2_messages(str(tmp_path / "bag" / "bag.mcap")):
        counts[m.channel.topic] += 1
        if m.channel.topic == bagmod.ESTIMATE_TOPIC:
            assert m.ros_msg.found and m.ros_msg.window == [20, 10, 24, 22]
            assert m.ros_msg.size == 0.1875
        if m.channel.topic == bagmod.DECISION_TOPIC:
            assert (m.ros_msg.source, m.ros_msg.reason, m.ros_msg.violated) == (
                "thresholds",
                "start",
                ["y"],
            )
        if m.channel.topic == bagmod.IMAGE_TOPIC:
            assert m.ros_msg.encoding == "rgb8" and m.ros_msg.header.frame_id == "camera_optical"
    topics = {
        bagmod.IMAGE_TOPIC, bagmod.CAMERA_INFO_TOPIC, bagmod.JOINT_STATES_TOPIC,
        bagmod.CAMERA_POSE_TOPIC, bagmod.INSTRUMENT_POSE_TOPIC, bagmod.ESTIMATE_TOPIC,
        bagmod.DECISION_TOPIC, bagmod.ACTION_TOPIC, bagmod.GROUND_TRUTH_TOPIC,
        bagmod.JOINT_TARGETS_TOPIC,
    }  # fmt: skip
    assert counts == dict.fromkeys(topics, 3)


def test_a_plain_mcap_file_reads_too(tmp_path: Path) -> None:
    _write_steps(tmp_path / "bag")
    frames = [f.image for f in read_images(tmp_path / "bag" / "bag.mcap")]
    assert len(frames) == 3 and all(
        np.array_equal(a, b) for a, b in zip(frames, _frames(3), strict=True)
    )


def test_reading_errors_are_clear(tmp_path: Path) -> None:
    _write_steps(tmp_path / "bag")
    with pytest.raises(BagError, match="no bag at"):
        BagReader(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(BagError, match="without metadata.yaml"):
        BagReader(tmp_path / "empty")
    (tmp_path / "x.txt").write_text("hi")
    with pytest.raises(BagError, match="neither a rosbag2 folder"):
        BagReader(tmp_path / "x.txt")
    with pytest.raises(BagTopicError, match="no topic '/nope'"):
        read_images(tmp_path / "bag", "/nope")
    with pytest.raises(BagMessageTypeError, match="JointState"):
        read_images(tmp_path / "bag", bagmod.JOINT_STATES_TOPIC)
    with BagWriter(tmp_path / "noimg", joint_names=["a"]) as w:
        w.write_joint_state(0, [1.0])
    with pytest.raises(BagTopicError, match="no image topic"):
        read_images(tmp_path / "noimg")


@pytest.mark.parametrize("cut", [0.5, 0.9])
def test_a_truncated_or_corrupt_bag_is_a_bag_error(tmp_path: Path, cut: float) -> None:
    _write_steps(tmp_path / "bag")
    mcap = tmp_path / "bag" / "bag.mcap"
    data = mcap.read_bytes()
    mcap.write_bytes(data[: int(len(data) * cut)])
    with pytest.raises(BagError):
        list(read_images(tmp_path / "bag"))
    mcap.write_bytes(b"\x89MCAP0\r\n" + bytes(200))
    with pytest.raises(BagError):
        list(read_images(tmp_path / "bag"))


def test_steps_keep_every_message_of_a_repeated_or_out_of_order_stamp(tmp_path: Path) -> None:
    """A foreign camera that stamps two frames alike: no frame or reading is merged away."""
    frames = _frames(5)
    stamps = [0, 300, 100, 100, 200]  # out of order, and 100 twice
    with BagWriter(tmp_path / "bag", arm=_Arm()) as w:
        for k, t in enumerate(stamps):
            w.write_image(t, frames[k])
            w.write_joint_state(t, [0.0, 0.0, 0.0, 0.05 + 0.001 * k])
    with BagReader(tmp_path / "bag") as r:
        steps = list(r.steps(_Arm.active_joint_names))
    assert [s.stamp_ns for s in steps] == [0, 100, 100, 200, 300]
    assert [s.step for s in steps] == [0, 1, 2, 3, 4]
    for s, k in zip(steps, [0, 2, 3, 4, 1], strict=True):  # each frame with its own reading
        assert np.array_equal(s.image, frames[k]) and s.q[3] == pytest.approx(0.05 + 0.001 * k)


def test_a_flipped_byte_inside_a_frame_is_a_bag_error(tmp_path: Path) -> None:
    """The writer fills in MCAP's chunk CRCs (rosbags leaves them 0: unchecked)."""
    from mcap.reader import make_reader

    records = _write_steps(tmp_path / "bag")
    mcap = tmp_path / "bag" / "bag.mcap"
    with mcap.open("rb") as f:  # every CRC is right: a validating reader reads it all
        assert sum(1 for _ in make_reader(f, validate_crcs=True).iter_messages()) > 3
    data = bytearray(mcap.read_bytes())
    at = data.find(records[1].image.tobytes()[:256])
    assert at > 0
    data[at + 1000] ^= 0x01  # one bit of a pixel of the second frame
    mcap.write_bytes(bytes(data))
    with pytest.raises(BagError, match="corrupt"):
        list(read_images(tmp_path / "bag"))


def test_a_recording_driver_records_what_the_arm_was_told(tmp_path: Path) -> None:
    """Readings on /joint_states, targets on /lapctl/joint_targets; the last hold holds the last target."""
    from lapctl.runtime import Controller, ControlLoop, DryRunDriver, Frame, ManualClock, Watchdog
    from lapctl.runtime.drivers import RecordingDriver

    clock = ManualClock(5.0)
    frames = iter(_frames(6))

    class Source:
        def read(self):
            return Frame(next(frames), clock(), 0)

        def close(self):
            pass

    class Policy:
        def reset(self, seed=None):
            pass

        def act(self, observation, info):
            return np.array([0.5, -0.25, 0.5], dtype=np.float32)

    class Logged(DryRunDriver):
        def __init__(self, q0):
            super().__init__(q0=q0)
            self.sent: list[np.ndarray] = []

        def command(self, q_target):
            super().command(q_target)
            self.sent.append(np.array(q_target))

    inner = Logged(q0=[0.0, 0.0, 0.0, 0.05])
    with RecordingDriver(inner, tmp_path / "bag", arm=_Arm(), clock=clock) as drv:
        loop = ControlLoop(Source(), Controller(Policy(), "continuous"), drv,
                           watchdog=Watchdog(lost_s=10), rate_hz=32, clock=clock, sleep=clock.sleep)  # fmt: skip
        r = loop.run(max_cycles=5)
    assert (r.commands, r.end) == (5, "cycles")
    with BagReader(tmp_path / "bag") as b:
        read = [np.asarray(m.message.position)[4:] for m in b.messages(bagmod.JOINT_STATES_TOPIC)]
        told = [np.asarray(m.message.position) for m in b.messages(bagmod.JOINT_TARGETS_TOPIC)]
    assert len(read) == 5 and np.array_equal(read[0], [0.0, 0.0, 0.0, 0.05])
    assert all(np.array_equal(a, b) for a, b in zip(read[1:], inner.sent[:4], strict=True))
    # five commands, then the loop's closing hold: it holds the arm at the last target, where
    # it is, not at the reading before that target
    assert len(told) == 6 and all(
        np.array_equal(a, b) for a, b in zip(told[:5], inner.sent, strict=True)
    )
    assert np.array_equal(told[5], inner.sent[-1]) and np.array_equal(inner.read(), told[5])


def test_a_bag_with_broken_yaml_is_one_line_at_the_command_line(tmp_path: Path, capsys) -> None:
    from lapctl.cli import main

    _write_steps(tmp_path / "bag")
    (tmp_path / "bag" / "metadata.yaml").write_text(": : [\n")
    with pytest.raises(BagError, match="cannot read the bag"):
        list(read_images(tmp_path / "bag"))
    assert main(["track", str(tmp_path / "bag"), "--out", str(tmp_path / "t.mp4")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "lapctl track: error: cannot read the bag" in err
    assert not (tmp_path / "t.mp4").exists()


def test_an_undecodable_image_encoding_is_an_image_encoding_error(tmp_path: Path) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = typestore()
    Image = ts.types["sensor_msgs/msg/Image"]
    header = bagmod._header(0, "cam")
    with Writer(tmp_path / "b", version=8, storage_plugin=StoragePlugin.MCAP) as w:
        c = w.add_connection("/depth", "sensor_msgs/msg/Image", typestore=ts)
        msg = Image(header=header, height=2, width=2, encoding="16UC1", is_bigendian=0, step=4,
                    data=np.zeros(8, np.uint8))  # fmt: skip
        w.write(c, 0, ts.serialize_cdr(msg, "sensor_msgs/msg/Image"))
    with pytest.raises(ImageEncodingError, match="16UC1"):
        list(read_images(tmp_path / "b"))


def test_other_encodings_decode_to_rgb(tmp_path: Path) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = typestore()
    Image = ts.types["sensor_msgs/msg/Image"]
    rgb = _frames(1)[0][:4, :5]
    with Writer(tmp_path / "b", version=8, storage_plugin=StoragePlugin.MCAP) as w:
        c = w.add_connection("/cam", "sensor_msgs/msg/Image", typestore=ts)
        padded = np.zeros((4, 5 * 3 + 1), np.uint8)  # a row step with padding
        padded[:, :15] = rgb[..., ::-1].reshape(4, 15)
        msg = Image(header=bagmod._header(0, ""), height=4, width=5, encoding="bgr8", is_bigendian=0,
                    step=16, data=padded.reshape(-1))  # fmt: skip
        w.write(c, 0, ts.serialize_cdr(msg, "sensor_msgs/msg/Image"))
        mono = Image(header=bagmod._header(1, ""), height=4, width=5, encoding="mono8", is_bigendian=0,
                     step=5, data=rgb[..., 0].reshape(-1).copy())  # fmt: skip
        w.write(c, 1, ts.serialize_cdr(mono, "sensor_msgs/msg/Image"))
    a, b = (f.image for f in read_images(tmp_path / "b"))
    assert np.array_equal(a, rgb)
    assert np.array_equal(b, np.repeat(rgb[..., :1], 3, axis=2))


def test_an_interrupted_writer_leaves_nothing(tmp_path: Path) -> None:
    with pytest.raises(RuntimeError, match="boom"):
        with BagWriter(tmp_path / "bag", camera=CameraIntrinsics(SIZE, SIZE)) as w:
            w.write_image(0, _frames(1)[0])
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []
    # an existing bag is untouched by a failed overwrite, and replaced by a complete one
    _write_steps(tmp_path / "bag")
    before = (tmp_path / "bag" / "metadata.yaml").read_text()
    with pytest.raises(BagError, match="exists already"):
        BagWriter(tmp_path / "bag")
    w = BagWriter(tmp_path / "bag", overwrite=True)
    w.write_image(0, _frames(1)[0])
    w.abort()
    assert (tmp_path / "bag" / "metadata.yaml").read_text() == before
    with BagWriter(tmp_path / "bag", overwrite=True) as w:
        w.write_image(5, _frames(1)[0])
    assert [f.stamp_ns for f in read_images(tmp_path / "bag")] == [5]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bag"]


def test_writer_refuses_bad_input(tmp_path: Path) -> None:
    with pytest.raises(BagError, match="is missing"):
        BagWriter(tmp_path / "no" / "bag")
    with pytest.raises(ConfigurationError, match="image_format"):
        BagWriter(tmp_path / "b", image_format="jpeg")  # type: ignore[arg-type]
    with BagWriter(tmp_path / "b", camera=CameraIntrinsics(16, 16)) as w:
        with pytest.raises(ConfigurationError, match="uint8 RGB"):
            w.write_image(0, np.zeros((16, 16), np.uint8))
        with pytest.raises(ConfigurationError, match="but the camera is 16x16"):
            w.write_image(0, np.zeros((8, 8, 3), np.uint8))
        with pytest.raises(ConfigurationError, match="stamp_ns"):
            w.write_image(-1, np.zeros((16, 16, 3), np.uint8))
        with pytest.raises(ConfigurationError, match="knows no joint names"):
            w.write_joint_state(0, [0.0])
        with pytest.raises(ConfigurationError, match="4x4"):
            w.write_camera_pose(0, np.eye(3))


def test_the_control_clock() -> None:
    from lapctl.sim.envs import CONTROL_PERIOD_S

    assert ControlClock().period_s == CONTROL_PERIOD_S
    assert ControlClock(0.05, start_ns=7).stamp_ns(3) == 150_000_007
    with pytest.raises(ConfigurationError):
        ControlClock(0.0)
    with pytest.raises(ConfigurationError):
        ControlClock().stamp_ns(-1)


def test_modules_import_neither_rosbags_nor_rerun() -> None:
    code = (
        "import sys, lapctl.runtime.bag, lapctl.runtime.viewer, lapctl.runtime.recording\n"
        "print([m for m in ('rosbags', 'rerun', 'mcap') if m in sys.modules])"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120
    )
    assert out.stdout.strip() == "[]"


def test_missing_rosbags_names_the_extra(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from lapctl.errors import MissingDependencyError

    for name in [m for m in sys.modules if m == "rosbags" or m.startswith("rosbags.")]:
        monkeypatch.setitem(sys.modules, name, None)  # type: ignore[arg-type]
    typestore.cache_clear()
    try:
        with pytest.raises(MissingDependencyError, match=r"lapctl\[ros\]"):
            BagWriter(tmp_path / "b")
    finally:
        monkeypatch.undo()
        typestore.cache_clear()


# -- episodes --------------------------------------------------------------------------------


def _gated_env(max_steps: int = 12):  # type: ignore[no-untyped-def]
    from lapctl.evaluation.controllers import build_controller
    from lapctl.task import make_env

    policy, mode = build_controller("ibvs-gated", "track", "A")
    env = make_env("track", scenario="A", image_size=SIZE, action_mode=mode, max_steps=max_steps)
    return env, policy


def test_a_recorded_episode_replays_to_the_same_estimates_and_decisions(tmp_path: Path) -> None:
    from lapctl.evaluation.episode import run_episode

    env, policy = _gated_env()
    rec = record_episode(env, policy, 3, "track", tmp_path / "ep")
    # recording changes nothing in the episode
    env2, policy2 = _gated_env()
    assert run_episode(env2, policy2, 3, "track").to_dict() | {"policy_ms": 0, "step_ms": 0} == (
        rec.result.to_dict() | {"policy_ms": 0, "step_ms": 0}
    )
    with BagReader(rec.bag) as r:
        counts = Counter(m.topic for m in r.messages())
        steps = list(r.steps())
    n = rec.result.steps
    assert counts[bagmod.IMAGE_TOPIC] == n + 1  # the frame after the last action too
    assert (
        counts[bagmod.ESTIMATE_TOPIC]
        == counts[bagmod.DECISION_TOPIC]
        == counts[bagmod.ACTION_TOPIC]
        == n
    )
    assert [s.stamp_ns for s in steps] == [ControlClock().stamp_ns(k) for k in range(n + 1)]
    assert steps[0].q is not None and steps[0].q.shape == (8,)
    replay = replay_episode(rec.bag)
    assert len(replay.recorded_estimates) == len(replay.recorded_decisions) == n
    assert replay.matches, replay.mismatches
    # the comparison can fail: other thresholds give other decisions
    from lapctl.decision import Thresholds

    tight = Thresholds.from_tolerance((0.01, 0.01, 0.002), size_target=0.15, band=1.0)
    assert not replay_episode(rec.bag, thresholds=tight).matches


def test_the_recorder_wrapper_feeds_any_sink(tmp_path: Path) -> None:
    from lapctl.evaluation.episode import run_episode

    class Sink:
        def __init__(self) -> None:
            self.records: list[StepRecord] = []

        def write_step(self, record: StepRecord) -> None:
            self.records.append(record)

    env, policy = _gated_env(5)
    sink = Sink()
    result = run_episode(EpisodeRecorder(env, [sink], policy=policy), policy, 1, "track")
    assert [r.step for r in sink.records] == list(range(result.steps + 1))
    assert all(r.estimate is not None and r.decision is not None for r in sink.records[:-1])
    assert sink.records[-1].action is None and sink.records[-1].estimate is None
    with pytest.raises(ConfigurationError, match="write_step"):
        EpisodeRecorder(env, [object()])  # type: ignore[list-item]


def test_a_policy_without_an_estimate_records_no_estimate_topic(tmp_path: Path) -> None:
    from lapctl.policies import make_policy
    from lapctl.task import make_env

    env = make_env("recover", scenario="A", image_size=SIZE, max_steps=4)
    rec = record_episode(
        env,
        make_policy("random", n_actions=6, seed=0),
        0,
        "recover",
        tmp_path / "r",
        image_format="png",
    )
    with BagReader(rec.bag) as r:
        assert bagmod.ESTIMATE_TOPIC not in r.topics and bagmod.DECISION_TOPIC not in r.topics
        assert r.image_topics == (bagmod.COMPRESSED_IMAGE_TOPIC,)
        assert bagmod.ACTION_TOPIC in r.topics


def test_an_episode_interrupted_by_an_exception_leaves_no_bag(tmp_path: Path) -> None:
    env, policy = _gated_env()

    class Boom(Exception):
        pass

    calls = 0
    act = policy.act

    def failing(obs, info):  # type: ignore[no-untyped-def]
        nonlocal calls
        calls += 1
        if calls == 3:
            raise Boom
        return act(obs, info)

    policy.act = failing  # type: ignore[method-assign]
    with pytest.raises(Boom):
        record_episode(env, policy, 0, "track", tmp_path / "ep", rerun_path=tmp_path / "ep.rrd")
    assert list(tmp_path.iterdir()) == []


def test_the_dqn_move_head_is_recorded_as_a_decision(tmp_path: Path) -> None:
    pytest.importorskip("torch")
    from lapctl.evaluation.controllers import build_controller, dqn_image_size
    from lapctl.runtime.bag import MoveHeadDecision
    from lapctl.task import make_env

    policy, mode = build_controller("dqn", "track", "A")
    env = make_env(
        "track", scenario="A", image_size=dqn_image_size(), action_mode=mode, max_steps=3
    )
    rec = record_episode(env, policy, 0, "track", tmp_path / "dqn")
    with BagReader(rec.bag) as r:
        decisions = [d for _, d in r.decisions()]
        actions = [m.message.index for m in r.messages(bagmod.ACTION_TOPIC)]
    assert len(decisions) == 3 and all(isinstance(d, MoveHeadDecision) for d in decisions)
    assert all(0.0 <= d.move_probability <= 1.0 for d in decisions)
    # the recorded action is the policy's (DQNTrackPolicy): the greedy action when the
    # head says move (or the model has a hold action of its own), else hold
    own_hold = policy.dqn.n_actions > 6  # type: ignore[attr-defined]
    assert actions == [d.action if d.move or own_hold else 6 for d in decisions]


def test_a_recording_driver_hands_an_odd_reading_to_the_watchdog_unchanged(tmp_path: Path) -> None:
    """A reading of truth values is the watchdog's to refuse, not the recorder's to make floats."""
    from lapctl.runtime import DryRunDriver, ManualClock, Watchdog
    from lapctl.runtime.drivers import RecordingDriver
    from lapctl.runtime.watchdog import Rule

    class Odd(DryRunDriver):
        def read(self):
            return [True, False, False, True]

    with RecordingDriver(Odd(), tmp_path / "bag", arm=_Arm(), clock=ManualClock()) as drv:
        raw = drv.read()
        assert raw == [True, False, False, True]  # was np.array([1.0, 0.0, 0.0, 1.0])
        assert Watchdog().check_reading(raw).rule is Rule.JOINT_READING
    with BagReader(tmp_path / "bag") as b:
        assert bagmod.JOINT_STATES_TOPIC not in b.topics  # nothing recorded as a position
