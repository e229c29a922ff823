"""Rerun recordings: the file opens with Rerun's own reader and holds the documented entities."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lapctl.errors import ConfigurationError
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
