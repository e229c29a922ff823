"""Scenario D's parts on their own: the cavity's triangles, the mesh clearance, the clutter's
path, the trajectories' floor, the visible fraction."""

import numpy as np
import pytest

from lapctl.errors import KinematicsError
from lapctl.kinematics.arm import LaparoscopeArm
from lapctl.kinematics.collision import CollisionModel, triangle_mesh
from lapctl.sim.cavity import CavityShape, cavity_obj, cavity_triangles
from lapctl.sim.instrument import CLUTTER_TROCAR, InstrumentModel
from lapctl.sim.projection import ProjectedMarker, marker_visible_fraction
from lapctl.sim.trajectories import ClutterPass, make_trajectory


def test_cavity_triangles_are_the_obj_mesh():
    shape = CavityShape(resolution=6)
    v, t = cavity_triangles(shape)
    lines = cavity_obj(shape).splitlines()
    obj_v = np.array([[float(x) for x in ln.split()[1:]] for ln in lines if ln.startswith("v ")])
    obj_f = np.array(
        [[int(c.split("/")[0]) - 1 for c in ln.split()[1:]] for ln in lines if ln.startswith("f ")]
    )
    np.testing.assert_allclose(v, obj_v, atol=1e-7)
    np.testing.assert_array_equal(t, obj_f)


def test_mesh_clearance_matches_the_plane_and_follows_the_offset():
    arm = LaparoscopeArm()
    cm = CollisionModel(arm)
    h = 0.15
    flat = triangle_mesh([[-h, -h, 0], [h, -h, 0], [h, h, 0], [-h, h, 0]], [[0, 1, 2], [0, 2, 3]])
    q = arm.home()
    assert cm.scope_to_mesh(q, flat) == pytest.approx(cm.scope_to_tissue(q), abs=1e-6)
    assert cm.scope_to_mesh(q, flat, (0.0, 0.0, 0.02)) == pytest.approx(
        cm.scope_to_tissue(q) - 0.02, abs=1e-6
    )
    cavity = triangle_mesh(*cavity_triangles(CavityShape(resolution=24)))
    assert 0.03 < cm.scope_to_mesh(q, cavity) < cm.scope_to_tissue(q)  # the relief is nearer
    with pytest.raises(KinematicsError):
        triangle_mesh([[0, 0, 0]], [[0, 1, 2]])
    with pytest.raises(KinematicsError):
        cm.scope_to_mesh(q, flat, (0.0, np.nan, 0.0))


def test_a_clutter_pass_crosses_the_line_of_sight_and_is_parked_outside_it():
    rng = np.random.default_rng(0)
    camera, target = np.array([0.0, 0.0, 0.1]), np.array([0.01, 0.0, 0.045])
    c = ClutterPass.draw(rng, camera, target, CLUTTER_TROCAR, window_s=3.0)
    assert 0.1 <= c.start_s <= 3.0 and 1.5 <= c.duration_s <= 3.0
    assert not c.active(c.start_s - 1e-3) and c.active(c.start_s + 0.5 * c.duration_s)
    sight = (camera - target) / np.linalg.norm(camera - target)
    rel = c.crossing_m - target
    assert np.linalg.norm(rel - np.dot(rel, sight) * sight) < 1e-12  # on the line of sight
    assert abs(np.dot(c.direction, sight)) < 1e-12  # pushed across it
    parked = c.tip_position(0.0)
    assert np.linalg.norm(parked - c.crossing_m) == pytest.approx(0.07)
    mid = c.tip_position(c.start_s + 0.5 * c.duration_s)  # deepest: beyond the line of sight
    assert np.dot(mid - c.crossing_m, c.direction) == pytest.approx(0.015)
    assert np.array_equal(c.tip_position(c.start_s + c.duration_s + 5), parked)
    # the pose of its instrument pivots about its own trocar
    T = InstrumentModel(CLUTTER_TROCAR).pose_from_marker(mid)
    axis = CLUTTER_TROCAR - T[:3, 3]
    assert np.allclose(np.cross(axis, T[:3, 2]), 0.0, atol=1e-12)


def test_trajectories_keep_above_a_floor():
    start = np.array([0.0, 0.0, 0.03])
    flat = make_trajectory("line", start, np.random.default_rng(1))
    raised = make_trajectory("line", start, np.random.default_rng(1), floor=lambda x, y: 0.04)
    for t in np.linspace(0, 8, 17):
        assert flat.position(t)[2] >= 0.012
        assert raised.position(t)[2] >= 0.052 - 1e-12
        np.testing.assert_array_equal(flat.position(t)[:2], raised.position(t)[:2])


def test_visible_fraction():
    pm = ProjectedMarker(np.zeros(3), np.zeros(2), 10.0, 8.0, 0.05, True, 100.0, True)
    mask = np.zeros((16, 16), dtype=bool)
    mask[:5, :10] = True
    assert marker_visible_fraction(pm, mask) == 0.5
    assert marker_visible_fraction(pm._replace(visible=False), mask) == 0.0
    mask[:] = True
    assert marker_visible_fraction(pm, mask) == 1.0


def test_motion_blur_does_not_fail_when_the_scope_moves_past_the_centre_point():
    # a bench in D stopped with "the scene point left the front of the camera between the
    # poses": the second instrument a few millimetres from the lens, then the scope inserted
    import gymnasium as gym
    import numpy as np

    env = gym.make("lapctl/LapRecover-v0", scenario="D", image_size=32)
    try:
        env.reset(seed=0)
        u = env.unwrapped
        T_before = u.arm.camera_pose(u._q)
        T_after = T_before.copy()
        T_after[:3, 3] += T_before[:3, 2] * 0.01  # 1 cm along the optical axis
        near = np.full((32, 32), 0.0, dtype=np.float32)  # the near plane at the centre
        u._blur_from, u._centre_depth_m = T_before, 0.002  # a point 2 mm in front
        assert np.array_equal(u._image_motion_px(T_after, near), np.zeros(2))
        u._blur_from, u._centre_depth_m = T_before, 0.05  # 5 cm: blurred along the motion
        T_side = T_before.copy()
        T_side[:3, 3] += T_before[:3, 0] * 0.002
        assert abs(u._image_motion_px(T_side, near)[0]) > 0.5
    finally:
        env.close()
