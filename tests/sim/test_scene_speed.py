"""What the scene does to draw less: it keeps the frames of states already drawn."""

import numpy as np
import pytest

from lapctl.camera import CameraIntrinsics
from lapctl.kinematics import LaparoscopeArm
from lapctl.sim.instrument import InstrumentModel
from lapctl.sim.scene import LaparoscopeScene

CAM = CameraIntrinsics(64, 64)


@pytest.fixture(scope="module")
def arm():
    return LaparoscopeArm()


def _counting(scene, monkeypatch):
    calls = []
    draw = scene._draw

    def counted(T, cam):
        calls.append(1)
        return draw(T, cam)

    monkeypatch.setattr(scene, "_draw", counted)
    return calls


def test_a_state_drawn_before_is_not_drawn_again_and_gives_the_same_frame(arm, monkeypatch):
    scene = LaparoscopeScene(arm, "A")
    try:
        scene.set_instrument_pose(InstrumentModel().pose_from_marker([0.0, 0.0, 0.04]))
        calls = _counting(scene, monkeypatch)
        q0 = arm.home()
        q1 = q0 + np.array([0.05, 0.0, 0.0, 0.0])
        frames = []
        for q in (q0, q1, q0, q1):
            scene.set_q(q)
            frames.append(scene.render(arm.camera_pose(q), CAM))
        assert len(calls) == 2  # q0 and q1 drawn once each
        for kept, drawn in ((frames[2], frames[0]), (frames[3], frames[1])):
            assert np.array_equal(kept[0], drawn[0]) and np.array_equal(kept[1], drawn[1])
        assert frames[0][1].any() and not np.array_equal(frames[0][0], frames[1][0])
        # reuse=False draws, and gives the same frame
        scene.set_q(q0)
        fresh = scene.render(arm.camera_pose(q0), CAM, reuse=False)
        assert len(calls) == 3
        assert np.array_equal(fresh[0], frames[0][0]) and np.array_equal(fresh[1], frames[0][1])
        # a caller writing into a returned frame does not change what is kept
        frames[0][0][:] = 0
        frames[0][1][:] = False
        again = scene.render(arm.camera_pose(q0), CAM)
        assert np.array_equal(again[0], fresh[0]) and np.array_equal(again[1], fresh[1])
    finally:
        scene.close()


@pytest.mark.parametrize("change", ["instrument", "texture", "tissue offset", "camera"])
def test_the_kept_frames_are_forgotten_when_the_scene_changes(arm, monkeypatch, change):
    scene = LaparoscopeScene(arm, "B")
    try:
        inst = InstrumentModel()
        scene.set_instrument_pose(inst.pose_from_marker([0.0, 0.0, 0.04]))
        q = arm.home()
        scene.set_q(q)
        T = arm.camera_pose(q)
        before = scene.render(T, CAM)
        calls = _counting(scene, monkeypatch)
        cam = CAM
        if change == "instrument":
            scene.set_instrument_pose(inst.pose_from_marker([0.01, 0.0, 0.04]))
        elif change == "texture":
            scene.set_texture_seed(3)
        elif change == "tissue offset":
            scene.set_tissue_offset([0.02, 0.0], 0.5)
        else:
            cam = CameraIntrinsics(64, 64, fov_y_deg=50.0)
        after = scene.render(T, cam)
        assert len(calls) == 1
        assert not np.array_equal(after[0], before[0])
    finally:
        scene.close()


def test_placing_the_instrument_where_it_is_keeps_the_frames(arm, monkeypatch):
    scene = LaparoscopeScene(arm, "A")
    try:
        pose = InstrumentModel().pose_from_marker([0.0, 0.0, 0.04])
        scene.set_instrument_pose(pose)
        q = arm.home()
        scene.set_q(q)
        scene.render(arm.camera_pose(q), CAM)
        calls = _counting(scene, monkeypatch)
        scene.set_instrument_pose(pose.copy())
        scene.render(arm.camera_pose(q), CAM)
        assert calls == []
    finally:
        scene.close()


def test_the_kept_frames_stay_within_their_byte_budget(arm, monkeypatch):
    import lapctl.sim.scene as scene_module

    frame_bytes = 64 * 64 * 3 + 64 * 64
    monkeypatch.setattr(scene_module, "_FRAME_MEMO_BYTES", 3 * frame_bytes)
    scene = LaparoscopeScene(arm, "A")
    try:
        scene.set_instrument_pose(InstrumentModel().pose_from_marker([0.0, 0.0, 0.04]))
        for k in range(5):
            q = arm.home() + np.array([0.02 * k, 0.0, 0.0, 0.0])
            scene.set_q(q)
            scene.render(arm.camera_pose(q), CAM)
        assert len(scene._frames) == 3
        assert scene._frame_bytes == 3 * frame_bytes
    finally:
        scene.close()


def test_the_bodies_are_drawn_instrument_then_tissue_then_arm(arm):
    """TinyRenderer draws in creation order and shades only what is nearer than the drawn."""
    import pybullet as p

    scene = LaparoscopeScene(arm, "A")
    try:
        assert scene.instrument_id < scene._tissue_id < scene.arm_id
        assert p.getNumBodies(physicsClientId=scene.client) == 3
    finally:
        scene.close()


def test_a_step_checks_the_tissue_clearance_once_and_reports_that_value(monkeypatch):
    import gymnasium as gym

    env = gym.make("lapctl/LapRecover-v0", scenario="A", image_size=64)
    try:
        u = env.unwrapped
        env.reset(seed=0)
        seen = []
        compute = u.collision.scope_to_tissue

        def counted(q):
            seen.append(np.array(q))
            return compute(q)

        monkeypatch.setattr(u.collision, "scope_to_tissue", counted)
        _, _, _, _, info = env.step(0)  # joint5+: a motion, checked, then reported
        assert len(seen) == 1 and np.array_equal(seen[0], info["q"])
        assert info["clearance_tissue_m"] == compute(info["q"])
    finally:
        env.close()


def test_leaving_out_the_back_facing_shaft_sectors_changes_no_frame(monkeypatch):
    import gymnasium as gym
    import pybullet as p

    from lapctl.sim.meshes import SHAFT_SECTORS

    env = gym.make("lapctl/LapRecover-v0", scenario="A", image_size=64)
    try:
        u = env.unwrapped
        scene = u._scene
        assert scene._shaft_sectors is not None
        link, rgba = scene._shaft_sectors[:2]
        hidden_counts = []
        for seed in range(12):  # start states: the marker and shaft in view
            env.reset(seed=seed)
            T = u.arm.camera_pose(u._q)
            culled = scene.render(T, u.render_camera, reuse=False)
            hidden_counts.append(int(scene._sector_hidden.sum()))
            with monkeypatch.context() as m:  # every sector drawn
                m.setattr(scene, "_hide_back_facing_sectors", lambda T: None)
                for k in range(SHAFT_SECTORS):
                    p.changeVisualShape(
                        scene.instrument_id,
                        link,
                        shapeIndex=k,
                        rgbaColor=rgba,
                        physicsClientId=scene.client,
                    )
                scene._sector_hidden[:] = False
                every = scene.render(T, u.render_camera, reuse=False)
            assert np.array_equal(culled[0], every[0]) and np.array_equal(culled[1], every[1])
            assert culled[1].any()
        # about half the sectors face away from the camera; never all (some face it)
        assert 0 < min(hidden_counts) and max(hidden_counts) < SHAFT_SECTORS
    finally:
        env.close()


def test_an_instrument_without_shaft_sectors_is_drawn_whole(arm, tmp_path, monkeypatch):
    import lapctl.sim.scene as scene_module
    from lapctl.assets import INSTRUMENT_URDF

    text = INSTRUMENT_URDF.read_text()
    start = text.index("<visual>", text.index('<link name="shaft">'))
    end = text.rindex("</visual>", 0, text.index("<collision>", start)) + len("</visual>")
    one = text[start:end].split("</visual>")[0] + "</visual>"
    mesh_dir = INSTRUMENT_URDF.parent.parent / "meshes"
    (tmp_path / "urdf").mkdir()
    (tmp_path / "meshes").symlink_to(mesh_dir)
    (tmp_path / "urdf" / "one.urdf").write_text(text[:start] + one + text[end:])
    monkeypatch.setattr(scene_module, "INSTRUMENT_URDF", tmp_path / "urdf" / "one.urdf")
    scene = LaparoscopeScene(arm, "A")
    try:
        assert scene._shaft_sectors is None
        scene.set_instrument_pose(InstrumentModel().pose_from_marker([0.0, 0.0, 0.04]))
        scene.set_q(arm.home())
        _, mask = scene.render(arm.camera_pose(arm.home()), CAM)
        assert mask.any()
    finally:
        scene.close()
