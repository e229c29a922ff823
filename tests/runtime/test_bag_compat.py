"""Bags written by an earlier lapctl (c06bf29, rosbags 0.11.9) read back the same and are written the same.

``data/c06bf29_raw`` and ``data/c06bf29_png`` were written from :func:`records` by
the code of commit c06bf29 (``tests/runtime/data/README.md``).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from lapctl.camera import CameraIntrinsics, LensDistortion
from lapctl.decision import MoveDecision
from lapctl.runtime.recording import StepRecord, same_decision, same_estimate
from lapctl.vision.estimate import InstrumentEstimate

DATA = Path(__file__).parent / "data"
SIZE = 16


class _Arm:
    active_joint_names = ("joint5", "joint6", "joint7", "joint8")
    setup_joint_values = {"joint1": 0.3, "joint2": 0.0, "joint3": 0.45, "joint4": 0.0}


def writer_kwargs(image_format: str) -> dict:  # type: ignore[type-arg]
    cam = CameraIntrinsics(SIZE, SIZE, lens=LensDistortion(-0.2, 0.05))
    return {"camera": cam, "arm": _Arm(), "image_format": image_format}


def records(image_format: str) -> list[StepRecord]:
    """Two steps with every part; the second with a DQN decision and a lost estimate."""
    rng = np.random.default_rng(7)
    T = np.eye(4)
    T[:3, 3] = (0.01, -0.02, 0.1)
    T[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]

    class Head:  # what the bag keeps of a DQNDecision
        move, move_probability, action = True, 0.75, 2

    est = InstrumentEstimate(
        True, np.array([7.5, 6.25]), 5.0, 3.0, 0.3, 0.9, np.array([-0.0625, -0.21875, 0.3125]),
        (4, 3, 8, 7), 12.5,
    )  # fmt: skip
    dec = MoveDecision(True, ("y",), "start", np.array([-0.03, -0.36, 0.0375]))
    common = dict(
        world_T_camera=T, rcm_error_m=1e-9, in_tolerance=False, out_of_bounds=True,
        world_T_instrument=T, joint_targets=[0.0, 0.0, 0.1, 0.06],
    )  # fmt: skip
    return [
        StepRecord(step=0, stamp_ns=1_000, image=rng.integers(0, 256, (SIZE, SIZE, 3), np.uint8),
                   q=[0.01, -0.02, 0.0, 0.05], features=[0.1, np.inf, 0.2], estimate=est,
                   decision=dec, action=3 if image_format == "raw" else np.array([0.5, -1.0, 0.25]),
                   **common),
        StepRecord(step=1, stamp_ns=100_001_000, image=rng.integers(0, 256, (SIZE, SIZE, 3), np.uint8),
                   q=[0.02, -0.02, 0.0, 0.05], features=[np.nan, 0.0, 0.0],
                   estimate=InstrumentEstimate.not_found(), decision=Head(), action=6, **common),
    ]  # fmt: skip


def _raw_messages(path: Path) -> list[tuple[str, str, int, str]]:
    from rosbags.rosbag2 import Reader

    with Reader(path) as r:
        return [
            (c.topic, c.msgtype, t, hashlib.sha256(raw).hexdigest()) for c, t, raw in r.messages()
        ]


@pytest.mark.parametrize("image_format", ["raw", "png"])
def test_an_old_bag_reads_back_as_it_was_written(image_format: str) -> None:
    pytest.importorskip("rosbags")
    from lapctl.runtime.bag import BagReader, MoveHeadDecision

    written = records(image_format)
    with BagReader(DATA / f"c06bf29_{image_format}") as r:
        assert r.camera_intrinsics() == CameraIntrinsics(SIZE, SIZE)
        read = list(r.steps(_Arm.active_joint_names))
    assert [s.stamp_ns for s in read] == [1_000, 100_001_000]
    for a, b in zip(written, read, strict=True):
        assert b.image is not None and np.array_equal(a.image, b.image)
        assert np.array_equal(a.q, b.q) and np.array_equal(a.joint_targets, b.joint_targets)
        assert np.allclose(a.world_T_camera, b.world_T_camera, atol=1e-12)
        assert np.allclose(a.world_T_instrument, b.world_T_instrument, atol=1e-12)
        assert np.array_equal(a.features, b.features, equal_nan=True)
        assert (b.in_tolerance, b.out_of_bounds, b.rcm_error_m) == (False, True, 1e-9)
        assert b.estimate is not None and same_estimate(a.estimate, b.estimate)
        assert np.array_equal(np.asarray(a.action), np.asarray(b.action))
    assert same_decision(written[0].decision, read[0].decision)
    assert read[1].decision == MoveHeadDecision(True, 0.75, 2)


@pytest.mark.parametrize("image_format", ["raw", "png"])
def test_the_writer_writes_the_old_bag_again(tmp_path: Path, image_format: str) -> None:
    """Every message (topic, type, stamp, CDR bytes), in order, and every message definition."""
    pytest.importorskip("rosbags")
    from rosbags.rosbag2 import Reader

    from lapctl.runtime.bag import BagWriter

    old = DATA / f"c06bf29_{image_format}"
    with BagWriter(tmp_path / "bag", **writer_kwargs(image_format)) as w:
        for r in records(image_format):
            w.write_step(r)
    assert _raw_messages(tmp_path / "bag") == _raw_messages(old)

    def definitions(path: Path) -> list[tuple[str, str, str]]:
        with Reader(path) as r:
            return [(c.topic, c.msgtype, c.msgdef.data) for c in r.connections]

    assert definitions(tmp_path / "bag") == definitions(old)
