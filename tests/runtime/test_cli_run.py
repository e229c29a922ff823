"""``lapctl run``: short real runs on the simulator and on a video file; bad flags exit 2."""

import importlib.util
import re

import cv2
import numpy as np
import pytest

from lapctl.cli import main
from lapctl.runtime import SimDriver, SimSource

HAS_BAGS = importlib.util.find_spec("lapctl.runtime.bag") is not None
needs_bags = pytest.mark.skipif(not HAS_BAGS, reason="lapctl.runtime.bag is not in this tree")


def _sim_frames(n, size=64):
    """``n`` frames of a tracking episode with the arm held (the instrument moves)."""
    source = SimSource.from_task("track", "A", image_size=size, trajectory="line", seed=1)
    try:
        driver = SimDriver(source)
        frames = []
        for _ in range(n):
            frames.append(source.read().image)
            driver.hold()
        return frames
    finally:
        source.close()


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    path = tmp_path_factory.mktemp("video") / "footage.mp4"
    frames = _sim_frames(20)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"mp4v"), 10.0, (64, 64))
    assert writer.isOpened()
    for frame in frames:
        writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    writer.release()
    return path


def test_sim_run_prints_the_latency_statistics(capsys):
    assert main(["run", "--source", "sim", "--controller", "ibvs", "--frames", "30"]) == 0
    out = capsys.readouterr().out
    # how many cycles miss their deadline (and are held for it) depends on the machine's load
    assert re.search(
        r"^30 cycles: 30 frames, \d+ commands, \d+ holds, \d+ deadline misses$", out, re.M
    )
    assert "capture-to-command latency: median" in out and "p99" in out
    assert "end: 30 cycles run" in out


def test_video_run_is_a_dry_run_to_the_end_of_the_file(video, capsys):
    assert main(["run", "--source", str(video), "--controller", "ibvs", "--rate", "60"]) == 0
    out = capsys.readouterr().out
    assert "(dry run)" in out and "20 cycles: 20 frames" in out  # the file's 20, then its end
    assert "capture-to-command latency: median" in out and "p99" in out
    assert "end: the source has no more frames" in out


def test_video_run_with_a_frame_limit(video, capsys):
    assert main(["run", "--source", str(video), "--controller", "ibvs-gated", "--frames", "5"]) == 0
    assert "5 cycles: 5 frames" in capsys.readouterr().out


def test_holds_are_printed_with_their_reasons(tmp_path, capsys):
    """A video of black frames: the tracker never finds the instrument; the arm is held."""
    path = tmp_path / "black.mp4"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"mp4v"), 10.0, (64, 64))
    for _ in range(20):
        writer.write(np.zeros((64, 64, 3), np.uint8))
    writer.release()
    assert main(["run", "--source", str(path), "--rate", "60", "--frozen-ms", "0"]) == 0
    out = capsys.readouterr().out
    assert "holds: tracker-lost x1" in out
    assert "hold [tracker-lost]: the instrument has not been found" in out
    assert "(blank frames)" in out


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--source", "sim", "--rate", "0"], "--rate must be a number > 0"),
        (["--source", "sim", "--rate", "5"], "--rate must be >= 10 Hz with --source sim"),
        (["--source", "sim", "--rate", "5000"], "--rate must be <= 1000 Hz"),
        (["--source", "sim", "--frames", "0"], "--frames must be in [1, "),
        (["--source", "sim", "--duration", "-1"], "--duration must be a number > 0"),
        (["--source", "sim", "--controller", "nope"], "unknown controller 'nope'"),
        (["--source", "no-such.mp4"], "no such file or folder"),
        (["--source", "sim", "--topic", "/x"], "--topic is for a bag source"),
        (["--source", "sim", "--stale-ms", "0"], "--stale-ms must be a number > 0"),
        (["--source", "sim", "--miss-limit", "0"], "--miss-limit must be an integer >= 1"),
        (["--source", "sim", "--seed", "-1"], "--seed must be"),
        (
            ["--source", "sim", "--image-size", "4"],
            "--image-size: width must be an integer in [8, 4096], got 4",
        ),
    ],
)
def test_bad_flags_exit_2_before_anything_is_written(args, message, tmp_path, capsys):
    record = tmp_path / "bag"
    assert main(["run", *args, "--record", str(record)]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not record.exists() and list(tmp_path.iterdir()) == []


def test_the_oracle_needs_the_simulator(video, capsys):
    assert main(["run", "--source", str(video), "--controller", "ibvs-oracle"]) == 2
    assert "ibvs-oracle reads the simulator's ground truth" in capsys.readouterr().err


def test_an_existing_folder_that_is_not_a_bag_is_refused(tmp_path, capsys):
    (tmp_path / "bag").mkdir()
    assert main(["run", "--source", "sim", "--frames", "2", "--record", str(tmp_path / "bag")]) == 2
    assert "exists and is not a bag" in capsys.readouterr().err
    assert list((tmp_path / "bag").iterdir()) == []


def test_an_existing_bag_is_replaced_as_render_replaces_one(tmp_path, capsys):
    from lapctl.runtime.bag import BagReader

    bag = str(tmp_path / "bag")
    assert main(["run", "--source", "sim", "--frames", "2", "--record", bag]) in (0, 1)
    assert main(["run", "--source", "sim", "--frames", "4", "--record", bag]) in (0, 1)
    with BagReader(bag) as reader:
        stamps = [m.stamp_ns for m in reader.messages(["/joint_states"])]
    assert len(stamps) > 2  # the second run's bag, not the first's


def test_frames_and_duration_exclude_each_other():
    with pytest.raises(SystemExit) as exc:
        main(["run", "--source", "sim", "--frames", "3", "--duration", "1"])
    assert exc.value.code == 2


@needs_bags
def test_record_writes_the_readings_and_commands_as_a_bag(tmp_path, capsys):
    from lapctl.runtime.bag import JOINT_STATES_TOPIC, JOINT_TARGETS_TOPIC, BagReader

    record = tmp_path / "run-bag"
    argv = ["run", "--source", "sim", "--frames", "10", "--rate", "20", "--record", str(record)]
    assert main(argv) == 0
    assert f"wrote {record}" in capsys.readouterr().out
    with BagReader(record) as bag:
        counts = {t: sum(1 for _ in bag.messages(t)) for t in bag.topics}
        targets = [m.message.position for m in bag.messages(JOINT_TARGETS_TOPIC)]
    # 10 readings and 10 commands, and the hold of the end
    assert counts == {JOINT_STATES_TOPIC: 10, JOINT_TARGETS_TOPIC: 11}
    assert all(len(p) == 4 and np.all(np.isfinite(p)) for p in targets)


@needs_bags
def test_bag_source_dry_run(tmp_path, capsys):
    from lapctl.runtime.bag import BagWriter

    path = tmp_path / "footage"
    with BagWriter(path) as bag:
        for k, frame in enumerate(_sim_frames(12)):
            bag.write_image(k * 100_000_000, frame)
    assert main(["run", "--source", str(path), "--controller", "ibvs", "--rate", "60"]) == 0
    out = capsys.readouterr().out
    assert "bag" in out and "12 cycles: 12 frames" in out
    assert "end: the source has no more frames" in out
