"""Rerun recordings: the file opens with Rerun's own reader and holds the documented entities."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from lapctl.errors import ConfigurationError
from lapctl.runtime.recording import StepRecord
from lapctl.runtime.viewer import ENTITIES, RerunWriter, bag_to_rerun, ellipse_outline

pytest.importorskip("rerun")
pytest.importorskip("rosbags")


def _entities(path: Path) -> set[str]:
    from rerun.chunk import RrdReader

    reader = RrdReader(path)
    assert len(reader.recordings()) == 1
    return {p.lstrip("/") for p in reader.store().schema().entity_paths()}


def _check(paths: set[str]) -> None:
    missing = [e for e in ENTITIES if e not in paths]
    assert not missing, f"missing entities: {missing}"
    assert {f"joints/joint{i}" for i in (5, 6, 7, 8)} <= paths
    assert any(p.startswith("world/arm/") and "visual_geometries" in p for p in paths)  # the URDF


def test_an_episode_and_its_bag_give_recordings_with_every_entity(tmp_path: Path) -> None:
    from lapctl.evaluation.controllers import build_controller
    from lapctl.kinematics import LaparoscopeArm
    from lapctl.runtime.recording import record_episode
    from lapctl.task import make_env

    policy, mode = build_controller("ibvs-gated", "track", "A")
    env = make_env("track", scenario="A", image_size=64, action_mode=mode, max_steps=6)
    rec = record_episode(env, policy, 2, "track", tmp_path / "ep", rerun_path=tmp_path / "ep.rrd")
    assert rec.rrd == tmp_path / "ep.rrd"
    _check(_entities(tmp_path / "ep.rrd"))
    out = bag_to_rerun(rec.bag, tmp_path / "from_bag.rrd", arm=LaparoscopeArm())
    _check(_entities(out))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ep", "ep.rrd", "from_bag.rrd"]


@pytest.fixture(scope="module")
def episode_rrd(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from lapctl.evaluation.controllers import build_controller
    from lapctl.runtime.recording import record_episode
    from lapctl.task import make_env

    tmp = tmp_path_factory.mktemp("rrd")
    policy, mode = build_controller("ibvs-gated", "track", "A")
    env = make_env("track", scenario="A", image_size=64, action_mode=mode, max_steps=8)
    return record_episode(env, policy, 3, "track", tmp / "ep", rerun_path=tmp / "ep.rrd").rrd


def _matrix(translation: Any, quaternion_xyzw: Any) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    if quaternion_xyzw is not None:
        T[:3, :3] = Rotation.from_quat(quaternion_xyzw).as_matrix()
    if translation is not None:
        T[:3, 3] = translation
    return T


def _frame_transforms(path: Path) -> list[tuple[str, int | None, str, str, np.ndarray]]:
    """Every transform between named frames: (entity, step or None if static, parent, child, T)."""
    from rerun.chunk import RrdReader

    out = []
    for chunk in RrdReader(path).store().stream():
        batch = chunk.to_record_batch()
        if "Transform3D:child_frame" not in batch.schema.names:
            continue
        col = {n: batch.column(n).to_pylist() for n in batch.schema.names
               if n == "step" or n.startswith("Transform3D:")}  # fmt: skip
        n = batch.num_rows
        ts, qs = (
            col.get("Transform3D:translation", [None] * n),
            col.get("Transform3D:quaternion", [None] * n),
        )
        for i in range(n):
            (parent,), (child,) = (
                col["Transform3D:parent_frame"][i],
                col["Transform3D:child_frame"][i],
            )
            T = _matrix(ts[i][0] if ts[i] else None, qs[i][0] if qs[i] else None)
            step = None if chunk.is_static else col["step"][i]
            out.append((chunk.entity_path.lstrip("/"), step, parent, child, T))
    return out


def test_each_arm_frame_has_one_definition_and_the_arm_carries_the_camera(
    episode_rrd: Path,
) -> None:
    import rerun as rr
    from rerun.chunk import RrdReader

    from lapctl.kinematics import LaparoscopeArm

    transforms = _frame_transforms(episode_rrd)
    # Rerun (re_tf) refuses a child frame that two entities define (the URDF loader's static
    # /tf_static holds every joint at zero): each frame is logged by one entity, static or not
    owners: dict[str, set[str]] = {}
    for entity, _, _, child, _ in transforms:
        owners.setdefault(child, set()).add(entity)
    assert {c: e for c, e in owners.items() if len(e) != 1} == {}
    arm = LaparoscopeArm()
    tree = rr.urdf.UrdfTree.from_file_path(arm.urdf_path)
    assert set(owners) == {j.child_link for j in tree.joints()} | {tree.root_link().name}
    static = {c: (p, T) for _, s, p, c, T in transforms if s is None}
    assert "tf_static" not in {e for e, *_ in transforms}
    # at every step, the URDF chain from the world to camera_optical is the camera's pose
    cameras = {}
    for chunk in RrdReader(episode_rrd).store().stream():
        batch = chunk.to_record_batch()
        if chunk.entity_path == "/world/camera" and "Transform3D:mat3x3" in batch.schema.names:
            for step, t, m in zip(batch.column("step").to_pylist(),
                                  batch.column("Transform3D:translation").to_pylist(),
                                  batch.column("Transform3D:mat3x3").to_pylist(), strict=True):  # fmt: skip
                T = np.eye(4)
                T[:3, :3] = np.reshape(m[0], (3, 3)).T  # Rerun's matrices are column-major
                T[:3, 3] = t[0]
                cameras[step] = T
    steps = sorted({s for _, s, *_ in transforms if s is not None})
    assert steps == sorted(cameras) and len(steps) == 9
    for k in steps:
        frames = dict(static) | {c: (p, T) for _, s, p, c, T in transforms if s == k}
        world_T, frame = np.eye(4), "camera_optical"
        while frame != "tf#/world":
            parent, T = frames[frame]
            world_T, frame = T @ world_T, parent
        np.testing.assert_allclose(world_T, cameras[k], atol=2e-6)


def _blueprint_views(path: Path) -> set[tuple[str, str]]:
    from rerun.chunk import RrdReader

    reader = RrdReader(path)
    (blueprint,) = reader.blueprints()
    views = set()
    for chunk in reader.stream(store=blueprint):
        batch = chunk.to_record_batch()
        if "ViewBlueprint:class_identifier" in batch.schema.names:
            kind = batch.column("ViewBlueprint:class_identifier").to_pylist()[-1][0]
            origin = batch.column("ViewBlueprint:space_origin").to_pylist()[-1][0]
            views.add((kind, origin.lstrip("/") or "/"))
    return views


def test_the_recording_holds_a_layout_of_the_views_of_what_it_logged(
    episode_rrd: Path, tmp_path: Path
) -> None:
    assert _blueprint_views(episode_rrd) == {
        ("2D", "world/camera"),  # the frame, the ellipse and the decision
        ("TextLog", "decision"),
        ("3D", "world"),  # the arm, the frustum and the trocar
        ("TimeSeries", "features"),
        ("TimeSeries", "/"),  # joints/** and rcm_error_m
    }
    # a tracking view (lapctl track): no arm, no 3-D view, no joints
    from lapctl.vision import InstrumentEstimate

    est = InstrumentEstimate(found=True, center=(8.0, 8.0), major=4.0, minor=2.0, angle=0.0,
                             features=(0.1, 0.0, 0.2))  # fmt: skip
    with RerunWriter(tmp_path / "t.rrd") as writer:
        writer.write_step(StepRecord(0, 0, image=np.zeros((16, 16, 3), np.uint8), estimate=est))
    assert _blueprint_views(tmp_path / "t.rrd") == {
        ("2D", "world/camera"),
        ("TimeSeries", "features"),
    }


def test_an_interrupted_writer_leaves_nothing_and_existing_files_are_kept(tmp_path: Path) -> None:
    with pytest.raises(RuntimeError):
        with RerunWriter(tmp_path / "a.rrd"):
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "a.rrd").write_bytes(b"old")
    with pytest.raises(ConfigurationError, match="exists already"):
        RerunWriter(tmp_path / "a.rrd")
    with pytest.raises(ConfigurationError, match="is missing"):
        RerunWriter(tmp_path / "no" / "a.rrd")


def test_ellipse_outline_lies_on_the_ellipse() -> None:
    pts = ellipse_outline([10.0, 5.0], 8.0, 4.0, 0.5)
    c, s = np.cos(0.5), np.sin(0.5)
    d = pts - [10.0, 5.0]
    u, v = d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c
    assert np.allclose((u / 4.0) ** 2 + (v / 2.0) ** 2, 1.0)
    assert np.array_equal(pts[0], pts[-1])


def test_a_frame_without_an_estimate_clears_the_previous_ellipse(tmp_path: Path) -> None:
    from rerun.chunk import RrdReader

    from lapctl.vision import InstrumentEstimate

    found = InstrumentEstimate.from_features([0.1, -0.2, 0.15], 64, 64)
    image = np.zeros((64, 64, 3), np.uint8)
    path = tmp_path / "e.rrd"
    with RerunWriter(path) as writer:
        writer.write_step(StepRecord(step=0, stamp_ns=0, image=image, estimate=found))
        writer.write_step(StepRecord(step=1, stamp_ns=100, image=image))  # read by no policy
    lines, clears = set(), set()
    for chunk in RrdReader(path).store().stream():
        if chunk.entity_path != "/world/camera/image/ellipse":
            continue
        batch = chunk.to_record_batch()
        steps = batch.column("step").to_pylist()
        for name in batch.schema.names:
            target = lines if name.startswith("LineStrips2D:strips") else None
            target = clears if name.startswith("Clear:") else target
            if target is not None:
                values = batch.column(name).to_pylist()
                target.update(s for s, v in zip(steps, values, strict=True) if v)
    assert lines == {0} and clears == {1}
