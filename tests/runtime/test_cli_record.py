"""The commands' bags and Rerun views: bench --record, render --record/--rerun, track on a bag."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from lapctl.cli import main
from lapctl.commands._record import bag_name
from lapctl.evaluation.cells import Cell, episode_seeds
from lapctl.runtime.bag import (
    COMPRESSED_IMAGE_TOPIC,
    ESTIMATE_TOPIC,
    IMAGE_TOPIC,
    BagReader,
    read_images,
)
from lapctl.runtime.recording import ControlClock, same_estimate

pytest.importorskip("rosbags")

# two controllers, two recovery batches of one episode each per cell, 64 px, a process pool
BENCH = ["bench", "--controllers", "random,ibvs-oracle", "--tasks", "recover", "--scenarios", "A"]
BENCH += ["--episodes", "2", "--batch-size", "1", "--image-size", "64", "--no-plots", "--quiet"]


def _results(out: Path) -> list[dict]:  # timings differ run to run; everything else must not
    cells = json.loads((out / "results.json").read_text())
    return [{k: v for k, v in c.items() if not k.endswith("_ms")} for c in cells]


def _first_seed(controller: str) -> int:
    return episode_seeds(0, Cell(controller, "recover", "A"), 2)[0]


@pytest.fixture(scope="module")
def bench_runs(tmp_path_factory):
    """The same bench with --record (2 worker processes) and without (in this process)."""
    root = tmp_path_factory.mktemp("bench")
    argv = [*BENCH, "--workers", "2", "--out", str(root / "rec"), "--record", str(root / "bags")]
    assert main(argv) == 0
    assert main([*BENCH, "--workers", "1", "--out", str(root / "plain")]) == 0
    return root


def test_bench_record_writes_the_first_episode_of_each_cell(bench_runs: Path) -> None:
    bags = bench_runs / "bags"
    names = {bag_name(c, "recover", "A", "-", _first_seed(c)) for c in ("random", "ibvs-oracle")}
    assert {p.name for p in bags.iterdir()} == names  # the second batch of each cell: not recorded
    meta = json.loads((bench_runs / "rec" / "meta.json").read_text())
    assert meta["record"] == {"folder": str(bags), "episodes_per_cell": 1, "image_format": "raw"}
    for cell in _results(bench_runs / "rec"):
        name = bag_name(cell["controller"], "recover", "A", "-", _first_seed(cell["controller"]))
        with BagReader(bags / name) as reader:
            steps = list(reader.steps(("joint5", "joint6", "joint7", "joint8")))
            assert reader.image_topics == (IMAGE_TOPIC,)
        # the bag's ground truth is the trace bench keeps of the same episode
        trace = np.array(cell["sample_trace_xy"])
        truth = np.array([s.features[:2] for s in steps])
        assert np.array_equal(truth[np.isfinite(truth).all(axis=1)], trace)
        assert all(s.image is not None and s.image.shape == (64, 64, 3) for s in steps)
        assert all(s.action is not None for s in steps[:-1]) and steps[-1].action is None


def test_bench_bags_open_with_mcap_ros2_support(bench_runs: Path) -> None:
    reader = pytest.importorskip("mcap_ros2.reader")
    name = bag_name("ibvs-oracle", "recover", "A", "-", _first_seed("ibvs-oracle"))
    with BagReader(bench_runs / "bags" / name) as bag:
        expected = len(list(bag.messages()))
    (mcap,) = (bench_runs / "bags" / name).glob("*.mcap")
    messages = list(reader.read_ros2_messages(str(mcap)))
    assert len(messages) == expected > 0
    images = [m.ros_msg for m in messages if m.channel.topic == IMAGE_TOPIC]
    assert images and all((i.encoding, i.width, i.height) == ("rgb8", 64, 64) for i in images)


def test_bench_results_are_the_same_with_and_without_record(bench_runs: Path) -> None:
    assert _results(bench_runs / "rec") == _results(bench_runs / "plain")


def test_a_resumed_bench_records_only_the_batches_it_plays(tmp_path, capsys, monkeypatch):
    import lapctl.evaluation.runner as runner

    argv = [*BENCH, "--workers", "1", "--episodes", "1", "--record", str(tmp_path / "bags")]
    argv += ["--record-format", "png", "--out", str(tmp_path / "out")]
    real, played = runner.run_batch, []

    def cut_after_one(batch):
        if played:
            raise KeyboardInterrupt  # Ctrl-C while the second cell plays
        played.append(batch)
        return real(batch)

    monkeypatch.setattr(runner, "run_batch", cut_after_one)
    assert main(argv) == 130
    first = tmp_path / "bags" / bag_name("random", "recover", "A", "-", _first_seed("random"))
    assert [p.name for p in (tmp_path / "bags").iterdir()] == [first.name]
    stamp = first.joinpath("metadata.yaml").stat().st_mtime_ns
    monkeypatch.setattr(runner, "run_batch", real)
    capsys.readouterr()
    assert main([*argv, "--resume"]) == 0
    assert "recorded 1 episode as bags" in capsys.readouterr().err
    assert len(list((tmp_path / "bags").iterdir())) == 2
    assert first.joinpath("metadata.yaml").stat().st_mtime_ns == stamp  # not played again
    with BagReader(first) as reader:
        assert reader.image_topics == (COMPRESSED_IMAGE_TOPIC,)


def test_record_episodes_takes_the_first_n_of_each_cell_across_batches() -> None:
    from lapctl.commands.bench import _RecordPlan, _with_recording
    from lapctl.evaluation.runner import make_batches

    cells = [Cell("random", "recover", "A"), Cell("random", "track", "A", "line")]
    batches = make_batches(cells, lambda c: 3, 0, 1, None, 64)
    plan = _RecordPlan(Path("/r"), 2, "png")
    recorded = _with_recording(batches, ["random"] * len(batches), plan)
    assert [len(b.record) for b in recorded] == [1, 1, 0, 1, 1, 0]
    assert recorded[3].record == (f"/r/random_track_A_line_seed{batches[3].seeds[0]}",)
    assert {b.record_format for b in recorded} == {"png"}
    assert [b.seeds for b in recorded] == [b.seeds for b in batches]


# ---------------------------------------------------------------- render


def _entities(path: Path) -> set[str]:
    from rerun.chunk import RrdReader

    return {p.lstrip("/") for p in RrdReader(path).store().schema().entity_paths()}


def test_render_records_the_rendered_episode_as_a_bag_and_a_rerun_view(tmp_path, capsys):
    pytest.importorskip("rerun")
    from lapctl.evaluation.controllers import build_controller
    from lapctl.runtime.recording import record_episode
    from lapctl.task import make_env

    args = ["render", "--controller", "ibvs", "--image-size", "64", "--scale", "1", "--seed", "4"]
    args += ["--out", str(tmp_path / "ep.gif"), "--record", str(tmp_path / "ep")]
    assert main([*args, "--rerun", str(tmp_path / "ep.rrd")]) == 0
    steps = int(capsys.readouterr().out.split(": ")[1].split(" steps")[0])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ep", "ep.gif", "ep.rrd"]
    # the same episode recorded by the library, for comparison
    policy, mode = build_controller("ibvs", "recover", "A")
    env = make_env("recover", "A", mode, 64)
    ref = record_episode(env, policy, 4, "recover", tmp_path / "ref")
    env.close()
    with BagReader(tmp_path / "ep") as got, BagReader(ref.bag) as want:
        a, b = list(got.steps()), list(want.steps())
        assert len(a) == len(b) == steps + 1 == ref.result.steps + 1
        assert all(np.array_equal(x.image, y.image) for x, y in zip(a, b, strict=True))
        pairs = list(zip(got.estimates(), want.estimates(), strict=True))
        assert pairs and all(x[0] == y[0] and same_estimate(x[1], y[1]) for x, y in pairs)
    assert {"world/camera/image", "world/camera/image/ellipse", "rcm_error_m"} <= _entities(
        tmp_path / "ep.rrd"
    )
    # a second render replaces the bag and the .rrd (as it replaces the GIF)
    assert main([*args, "--record-format", "png"]) == 0
    with BagReader(tmp_path / "ep") as got:
        assert got.image_topics == (COMPRESSED_IMAGE_TOPIC,)
    assert not list(tmp_path.glob(".*"))  # no temporary left


# ---------------------------------------------------------------- track


@pytest.fixture(scope="module")
def episode_bag(tmp_path_factory) -> Path:
    """A bag of a short tracking episode (64 px), written by record_episode."""
    from lapctl.evaluation.controllers import build_controller
    from lapctl.runtime.recording import record_episode
    from lapctl.task import make_env

    root = tmp_path_factory.mktemp("track")
    policy, mode = build_controller("ibvs-gated", "track", "A")
    env = make_env("track", "A", mode, 64, "curve", max_steps=10)
    try:
        clock = ControlClock(start_ns=1_700_000_000_123_456_789)  # stamps of its own
        return record_episode(env, policy, 5, "track", root / "episode", clock=clock).bag
    finally:
        env.close()


def _csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_track_on_a_bag_gives_the_estimates_of_the_same_frames_as_images(
    episode_bag: Path, tmp_path: Path, capsys
) -> None:
    pytest.importorskip("rerun")
    frames = list(read_images(episode_bag))
    folder = tmp_path / "frames"
    folder.mkdir()
    for i, f in enumerate(frames):  # PNG: lossless
        cv2.imwrite(str(folder / f"{i:04d}.png"), cv2.cvtColor(f.image, cv2.COLOR_RGB2BGR))
    assert main(["track", str(folder), "--out", str(tmp_path / "images"), "--no-progress"]) == 0
    argv = ["track", str(episode_bag), "--out", str(tmp_path / "bag"), "--no-progress"]
    assert main([*argv, "--rerun", str(tmp_path / "track.rrd")]) == 0
    assert "track_bag" in capsys.readouterr().out
    rows = _csv(tmp_path / "bag" / "track.csv")
    assert rows == _csv(tmp_path / "images" / "track.csv") and len(rows) == len(frames)
    assert not (tmp_path / "images" / "track_bag").exists()  # images: no bag unless --bag
    (mcap,) = episode_bag.glob("*.mcap")  # the MCAP file alone reads the same
    assert main(["track", str(mcap), "--out", str(tmp_path / "mcap"), "--no-progress"]) == 0
    assert _csv(tmp_path / "mcap" / "track.csv") == rows
    with BagReader(tmp_path / "bag" / "track_bag") as out:
        assert set(out.topics) == {COMPRESSED_IMAGE_TOPIC, "/camera/camera_info", ESTIMATE_TOPIC}
        estimates = list(out.estimates())
        images = list(out.images())
        camera = out.camera_intrinsics()
    assert [t for t, _ in estimates] == [f.stamp_ns for f in frames] == [i.stamp_ns for i in images]
    assert [str(int(e.found)) for _, e in estimates] == [r["found"] for r in rows]
    assert [f"{e.features[0]:.6f}" for _, e in estimates] == [r["x"] for r in rows]
    assert all(np.array_equal(a.image, b.image) for a, b in zip(images, frames, strict=True))
    with BagReader(episode_bag) as src:
        assert camera == src.camera_intrinsics()
    assert {"world/camera/image", "world/camera/image/ellipse", "features/estimate/x"} <= _entities(
        tmp_path / "track.rrd"
    )


def test_track_bag_option_writes_a_bag_for_a_folder_of_images(tmp_path: Path) -> None:
    frames = [f.image for f in read_images(_frames_bag(tmp_path))]
    folder = tmp_path / "frames"
    folder.mkdir()
    for i, f in enumerate(frames):
        cv2.imwrite(str(folder / f"{i:04d}.png"), cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    argv = ["track", str(folder), "--out", str(tmp_path / "o"), "--no-progress", "--no-video"]
    assert main([*argv, "--bag", "--fps", "20"]) == 0
    with BagReader(tmp_path / "o" / "track_bag") as out:
        assert [t for t, _ in out.estimates()] == [k * 50_000_000 for k in range(len(frames))]
        assert out.camera_intrinsics() is None  # a folder of images knows no camera
    assert sorted(p.name for p in (tmp_path / "o").iterdir()) == ["track.csv", "track_bag"]


def _frames_bag(tmp_path: Path) -> Path:
    """A small bag of 4 synthetic frames with a red marker."""
    from lapctl.runtime.bag import BagWriter
    from lapctl.vision.synthetic import draw_ellipse, tissue_background

    bg = tissue_background((64, 64), np.random.default_rng(0), textured=False)
    with BagWriter(tmp_path / "frames_bag") as bag:
        for k in range(4):
            bag.write_image(k, draw_ellipse(bg, (20.0 + 4 * k, 30.0), 12.0, 8.0, 0.0))
    return tmp_path / "frames_bag"


def test_track_unknown_topic_is_refused_with_the_topic_list(episode_bag, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["track", str(episode_bag), "--topic", "/nope", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "no topic '/nope'" in err and IMAGE_TOPIC in err and ESTIMATE_TOPIC in err
    assert main(["track", str(episode_bag), "--topic", ESTIMATE_TOPIC, "--out", str(out)]) == 2
    assert "not sensor_msgs/msg/Image" in capsys.readouterr().err
    assert not out.exists()


# ---------------------------------------------------------------- refused paths


@pytest.fixture
def places(tmp_path: Path) -> Path:
    (tmp_path / "file").write_text("x")
    (tmp_path / "folder").mkdir()
    (tmp_path / "folder" / "keep.txt").write_text("x")
    (tmp_path / "abag").mkdir()
    (tmp_path / "abag" / "metadata.yaml").write_text("x")
    return tmp_path


def _tree(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--record", "{t}/file"], "is a file, not a folder"),
        (["--record", "{t}/file/sub"], "is a file, not a folder"),
        (["--record", "{t}/abag"], "is a bag"),
        (["--record", ""], "must name a folder"),
        (["--record", "{t}/out"], "names the --out folder"),
        (["--record-episodes", "2"], "belongs to --record"),
        (["--record-format", "png"], "belongs to --record"),
        (["--record", "{t}/bags", "--record-episodes", "0"], "--record-episodes must be in"),
    ],
)
def test_bench_refuses_bad_record_paths_before_writing(places, capsys, extra, message):
    before = _tree(places)
    argv = [*BENCH, "--workers", "1", "--out", str(places / "out")]
    assert main([*argv, *(e.format(t=places) for e in extra)]) == 2
    assert message in capsys.readouterr().err
    assert _tree(places) == before  # neither --out nor --record was made


def test_bench_keeps_a_non_bag_where_a_bag_would_go(places, capsys):
    name = bag_name("random", "recover", "A", "-", _first_seed("random"))
    (places / "folder" / name).mkdir()
    before = _tree(places)
    argv = [*BENCH, "--workers", "1", "--out", str(places / "out")]
    assert main([*argv, "--record", str(places / "folder")]) == 2
    assert "exists and is not a bag" in capsys.readouterr().err
    assert _tree(places) == before


def test_a_suite_records_its_columns(tmp_path: Path) -> None:
    argv = ["bench", "--suite", "scenarios", "--controllers", "random", "--scenarios", "A"]
    argv += ["--episodes", "1", "--image-size", "64", "--workers", "1", "--no-plots", "--quiet"]
    assert main([*argv, "--out", str(tmp_path / "o"), "--record", str(tmp_path / "b")]) == 0
    name = bag_name("random", "recover", "A", "-", _first_seed("random"))
    assert [p.name for p in (tmp_path / "b").iterdir()] == [name]
    assert json.loads((tmp_path / "o" / "suite.json").read_text())["meta"]["record"]["folder"]


def test_bench_without_the_ros_extra_is_refused_before_writing(places, capsys, monkeypatch):
    import lapctl.runtime.bag as bag
    from lapctl.errors import MissingDependencyError

    def missing():
        raise MissingDependencyError("rosbags", "ros")

    monkeypatch.setattr(bag, "typestore", missing)
    before = _tree(places)
    argv = [*BENCH, "--workers", "1", "--out", str(places / "out")]
    assert main([*argv, "--record", str(places / "bags")]) == 2
    assert "pip install 'lapctl[ros]'" in capsys.readouterr().err
    assert _tree(places) == before


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--record", "{t}/folder"], "exists and is not a bag"),
        (["--record", "{t}/file"], "exists and is not a bag"),
        (["--record", "{t}/missing/bag"], "is missing"),
        (["--rerun", "{t}/ep.txt"], "must end in .rrd"),
        (["--rerun", "{t}/missing/ep.rrd"], "is missing"),
        (["--record", "{t}/x.rrd", "--rerun", "{t}/x.rrd"], "the same path"),
        (["--record-format", "png"], "belongs to --record"),
    ],
)
def test_render_refuses_bad_record_paths_before_writing(places, capsys, extra, message):
    before = _tree(places)
    argv = ["render", "--controller", "random", "--image-size", "32", "--scale", "1"]
    argv += ["--out", str(places / "ep.gif"), *(e.format(t=places) for e in extra)]
    assert main(argv) == 2
    assert message in capsys.readouterr().err
    assert _tree(places) == before


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--rerun", "{t}/t.mp4"], "must end in .rrd"),
        (["--rerun", "{t}/folder"], "must end in .rrd"),
        (["--topic", "/camera/image_raw"], "is not one"),
    ],
)
def test_track_refuses_bad_paths_before_writing(places, capsys, extra, message):
    video = places / "frames"
    video.mkdir()
    cv2.imwrite(str(video / "0.png"), np.zeros((16, 16, 3), np.uint8))
    before = _tree(places)
    argv = ["track", str(video), "--out", str(places / "out"), *(e.format(t=places) for e in extra)]
    assert main(argv) == 2
    assert message in capsys.readouterr().err
    assert _tree(places) == before
