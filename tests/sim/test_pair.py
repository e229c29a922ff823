"""Two instruments (``instruments=2``): the envs, their ground truth and rules, the trajectories."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env

import lapctl  # noqa: F401  (registers the envs)
from lapctl.errors import ConfigurationError
from lapctl.sim.instrument import INSTRUMENT_TROCAR, MARKER_OFFSET_M, PAIR_TROCAR
from lapctl.sim.scene import MARKER_RGBA, PAIR_MARKER_RGBA
from lapctl.sim.trajectories import BimanualTrajectory, make_pair_trajectories
from lapctl.task import HOLD_ACTION, PAIR_TASK, TaskSpec, make_env, markers_in_box, pair_features

RECOVER, TRACK = "lapctl/LapRecover-v0", "lapctl/LapTrack-v0"
TARGET_PAIR = [[-0.5, 0.0, 0.15], [0.5, 0.0, 0.15]]


def _pinhole(env, point_world):
    """Normalised (x, y) of a world point through the env's pinhole camera at its q."""
    u = env.unwrapped
    T = u.arm.camera_pose(u._q)
    p = T[:3, :3].T @ (np.asarray(point_world) - T[:3, 3])
    sx, sy = u.camera.feature_to_metric_scale()
    return np.array([p[0] / p[2] / sx, p[1] / p[2] / sy]), p[2]


@pytest.mark.parametrize("scenario", ["A", "B", "C"])
def test_per_instrument_features_are_the_pinhole_projection_of_the_placed_markers(scenario):
    env = gym.make(RECOVER, scenario=scenario, instruments=2)
    want = np.array([[-0.4, 0.3, 0.14], [0.3, 0.25, 0.17]])
    _, info = env.reset(seed=0, options={"features": want})
    u = env.unwrapped
    for i, inst in enumerate(info["instruments"]):
        assert inst["name"] == ("left", "right")[i] and inst["visible"]
        T = inst["world_T_instrument"]
        np.testing.assert_array_equal(inst["tip_world"], T[:3, 3])
        trocar = (INSTRUMENT_TROCAR, PAIR_TROCAR)[i]
        axis = trocar - T[:3, 3]  # the shaft passes through its own trocar
        np.testing.assert_allclose(axis / np.linalg.norm(axis), T[:3, 2], atol=1e-12)
        marker = T[:3, 3] + MARKER_OFFSET_M * T[:3, 2]
        xy, depth = _pinhole(env, marker)
        # the centroid of the visible part lies within 1.5 px of the projected centre
        np.testing.assert_allclose(inst["features"][:2], xy, atol=1.5 / 64)
        size = u.instrument.marker_diameter_m * u.camera.fx / (depth * u.camera.width)
        assert abs(inst["features"][2] / size - 1) < 0.25  # the shaft hides a strip
        np.testing.assert_allclose(inst["features"], want[i], atol=0.02)  # placed as asked
    f = [inst["features"] for inst in info["instruments"]]
    np.testing.assert_array_equal(info["pair_features"], pair_features(*f))
    np.testing.assert_array_equal(info["features"], info["pair_features"])  # focus midpoint
    assert info["both_in_view"]
    env.close()


def test_the_second_marker_has_its_own_colour_and_scenario_c_draws_neither():
    assert PAIR_MARKER_RGBA != MARKER_RGBA
    for scenario in ("A", "C"):
        env = gym.make(RECOVER, scenario=scenario, instruments=2)
        obs, info = env.reset(seed=0, options={"features": TARGET_PAIR})
        img = obs.astype(float) / 255
        for inst, rgba in zip(info["instruments"], (MARKER_RGBA, PAIR_MARKER_RGBA), strict=True):
            k = int(np.argmax(rgba[:3]))  # green for the first, blue for the second
            hue = (img[..., k] > 0.5) & (np.delete(img, k, axis=2).max(axis=2) < 0.5 * img[..., k])
            ys, xs = np.nonzero(hue)
            if scenario == "C":
                assert not hue.any()  # neither marker drawn
                continue
            assert hue.sum() >= 10  # its own colour, about where its features say
            centre = np.array([xs.mean(), ys.mean()])
            assert np.linalg.norm(centre - inst["marker_center_px"]) < 3.0
        env.close()


def test_recovery_starts_are_outside_tolerance_inside_the_failure_box_and_both_in_view():
    env = gym.make(RECOVER, instruments=2, image_size=64)
    for seed in range(6):
        _, info = env.reset(seed=seed)
        assert info["both_in_view"] and not info["in_tolerance"] and not info["out_of_bounds"]
        assert not PAIR_TASK.in_tolerance(info["pair_features"])
        assert markers_in_box([i["features"] for i in info["instruments"]])
    env.close()


def test_recovery_success_needs_the_pair_in_tolerance_and_pays_plus_three():
    env = gym.make(RECOVER, instruments=2)
    start = [[-0.5, 0.16, 0.15], [0.5, 0.16, 0.15]]  # my 0.16: one 2-degree step from the box
    outcomes = []
    for a in range(6):
        env.reset(seed=0, options={"features": start})
        _, r, term, _, info = env.step(a)
        rule = PAIR_TASK.in_tolerance(info["pair_features"]) and info["both_in_view"]
        assert info["in_tolerance"] == rule
        assert (r == 3.0) == (rule and term)
        if not rule:
            assert not term and -1.0 <= r <= 0.0
        outcomes.append(r == 3.0 and info["success"])
    assert any(outcomes)
    env.close()


def test_recovery_fails_when_either_marker_leaves_the_box_though_the_pair_is_inside():
    env = gym.make(RECOVER, instruments=2)
    start = [[-0.86, 0.0, 0.15], [0.3, 0.0, 0.15]]
    failed = []
    for a in range(4):
        _, info0 = env.reset(seed=0, options={"features": start})
        assert not info0["out_of_bounds"]
        _, r, term, _, info = env.step(a)
        f = [i["features"] for i in info["instruments"]]
        assert not PAIR_TASK.out_of_bounds(info["pair_features"])
        if info["out_of_bounds"]:
            assert r == -3.0 and term and not markers_in_box(f, PAIR_TASK)
            failed.append(a)
    assert failed
    env.close()


def test_focus_left_and_right_serve_one_instrument_at_the_papers_target():
    for focus, k in (("left", 0), ("right", 1)):
        env = gym.make(TRACK, instruments=2, focus=focus, trajectory="line", max_steps=3)
        _, info = env.reset(seed=1)
        np.testing.assert_array_equal(env.unwrapped.task.target, TaskSpec().target)
        np.testing.assert_array_equal(env.unwrapped.task.tolerance, TaskSpec().tolerance)
        np.testing.assert_array_equal(info["features"], info["instruments"][k]["features"])
        assert TaskSpec().in_tolerance(info["features"]) and info["both_in_view"]
        env.close()


def test_tracking_starts_at_the_pair_target_and_fails_when_a_marker_leaves():
    env = gym.make(TRACK, instruments=2, trajectory="random", max_steps=100, image_size=64)
    _, info = env.reset(seed=0)
    np.testing.assert_allclose(info["pair_features"], PAIR_TASK.target, atol=0.02)
    assert info["in_tolerance"]
    for _ in range(100):  # the camera holds: the instruments wander
        _, r, term, trunc, info = env.step(HOLD_ACTION)
        f = [i["features"] for i in info["instruments"]]
        raw = [env.unwrapped._gt[0], env.unwrapped._gt_pair[0]]
        assert info["out_of_bounds"] == (
            not markers_in_box(raw, PAIR_TASK) or PAIR_TASK.out_of_bounds(info["pair_features"])
        )
        assert info["both_in_view"] == all(np.isfinite(x).all() for x in f)
        if term:
            assert r == -3.0 and info["success"] is False
        if term or trunc:
            break
    env.close()


def test_bimanual_one_hand_moves_while_the_other_holds_measured_from_the_tips():
    env = gym.make(TRACK, instruments=2, trajectory="bimanual", max_steps=120, image_size=64)
    _, info = env.reset(seed=4)
    tips = [np.stack([i["tip_world"] for i in info["instruments"]])]
    for _ in range(120):
        _, _, term, trunc, info = env.step(HOLD_ACTION)
        tips.append(np.stack([i["tip_world"] for i in info["instruments"]]))
        if term or trunc:
            break
    env.close()
    step = np.linalg.norm(np.diff(np.array(tips), axis=0), axis=2)  # (steps, 2) in m
    moving = step > 1e-9
    assert not np.any(moving.all(axis=1)), "both hands moved in one step"
    assert moving[:, 0].any() and moving[:, 1].any()
    assert (~moving).all(axis=1).any()  # pauses with both still
    # the strokes take turns: the moving hand changes from one stroke to the next
    turns = [int(np.argmax(m)) for m in moving if m.any()]
    runs = [h for j, h in enumerate(turns) if j == 0 or h != turns[j - 1]]
    strokes = BimanualTrajectory.pair([np.zeros(3)] * 2, np.random.default_rng(0), 12.0)
    assert len(runs) >= 3 and all(a != b for a, b in zip(runs, runs[1:], strict=False))
    assert all(len(h.strokes) >= 2 for h in strokes)
    assert step.max() < 0.025 * 0.1 * 1.2  # below ~25 mm/s


def test_bimanual_schedule_alternates_without_overlap():
    left, right = BimanualTrajectory.pair([np.zeros(3), np.ones(3)], np.random.default_rng(3), 30.0)
    strokes = sorted(
        [(k.start_s, k.duration_s, 0) for k in left.strokes]
        + [(k.start_s, k.duration_s, 1) for k in right.strokes]
    )
    for (t0, d0, h0), (t1, _, h1) in zip(strokes, strokes[1:], strict=False):
        assert h0 != h1 and t1 - (t0 + d0) >= BimanualTrajectory.pause_s[0] - 1e-12
    for t in np.linspace(0, 30, 301):
        assert not (left.moving(t) and right.moving(t))
    np.testing.assert_array_equal(left.position(0.0), np.array([0, 0, 0.012]))  # above z = 0
    a = make_pair_trajectories(
        "line", [np.zeros(3) + 0.05, np.ones(3) * 0.05], np.random.default_rng(1)
    )
    assert not np.allclose(a[0].position(2.0) - a[0].start, a[1].position(2.0) - a[1].start)


@pytest.mark.parametrize("env_id", [RECOVER, TRACK])
def test_reset_determinism_with_two_instruments(env_id):
    kwargs = {"trajectory": "bimanual"} if env_id == TRACK else {}

    def rollout(seed):
        env = gym.make(env_id, instruments=2, image_size=64, max_steps=8, **kwargs)
        obs, info = env.reset(seed=seed)
        env.action_space.seed(seed)
        frames, feats = [obs], [info["pair_features"]]
        for _ in range(8):
            obs, _, term, trunc, info = env.step(env.action_space.sample())
            frames.append(obs)
            feats.append(info["pair_features"])
            if term or trunc:
                break
        env.close()
        return np.array(frames), np.array(feats)

    a, b, c = rollout(5), rollout(5), rollout(6)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.array_equal(a[0], c[0])  # tracking starts alike; the motions differ


@pytest.mark.parametrize("env_id", [RECOVER, TRACK])
def test_env_checker_with_two_instruments(env_id):
    env = gym.make(env_id, instruments=2, image_size=64, max_steps=8)
    gym_check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_scenario_d_takes_two_instruments_beside_its_clutter():
    env = gym.make(TRACK, scenario="D", instruments=2, trajectory="curve", max_steps=4)
    _, info = env.reset(seed=0)
    assert info["both_in_view"] and len(info["instruments"]) == 2 and "appearance" in info
    for _ in range(4):
        _, _, _, _, info = env.step(HOLD_ACTION)
    assert np.isfinite(info["pair_features"]).all()
    env.close()


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"instruments": 3}, "instruments must be 1 or 2"),
        ({"instruments": 0}, "instruments must be 1 or 2"),
        ({"instruments": True}, "instruments must be 1 or 2"),
        ({"instruments": "2"}, "instruments must be 1 or 2"),
        ({"instruments": 2, "focus": "top"}, "unknown focus 'top'; allowed: midpoint, left, right"),
        ({"focus": "left"}, "focus='left' chooses between two instruments; it needs instruments=2"),
    ],
)
@pytest.mark.parametrize("task", ["recover", "track"])
def test_bad_instrument_options_are_refused(task, kwargs, message):
    with pytest.raises(ConfigurationError, match=message):
        make_env(task, **kwargs)


def test_bimanual_needs_two_instruments():
    with pytest.raises(ConfigurationError, match="'bimanual' moves two hands in turn"):
        make_env("track", trajectory="bimanual")
    with pytest.raises(ConfigurationError, match="unknown trajectory 'zigzag'"):
        make_env("track", trajectory="zigzag", instruments=2)


def test_bad_two_instrument_reset_features_are_refused():
    env = gym.make(RECOVER, instruments=2)
    with pytest.raises(ConfigurationError, match="two rows of three finite numbers"):
        env.reset(options={"features": (0.0, 0.0, 0.5)})
    with pytest.raises(ConfigurationError, match="outside the failure box"):
        env.reset(options={"features": [[-0.95, 0.0, 0.15], [0.5, 0.0, 0.15]]})
    env.close()


def test_one_instrument_is_unchanged_by_the_new_options():
    a = gym.make(TRACK, trajectory="line", max_steps=4)
    b = gym.make(TRACK, trajectory="line", max_steps=4, instruments=1, focus="midpoint")
    oa, ia = a.reset(seed=7)
    ob, ib = b.reset(seed=7)
    for _ in range(4):
        oa, *_, ia = a.step(HOLD_ACTION)
        ob, *_, ib = b.step(HOLD_ACTION)
        np.testing.assert_array_equal(oa, ob)
    assert set(ia) == set(ib) and "instruments" not in ia and "pair_features" not in ia
    a.close()
    b.close()


def test_the_scene_keeps_the_second_marker_apart():
    from lapctl.errors import SimulationError
    from lapctl.kinematics import LaparoscopeArm
    from lapctl.sim.scene import LaparoscopeScene

    one = LaparoscopeScene(LaparoscopeArm(), "A")
    with pytest.raises(SimulationError, match="the scene has one instrument"):
        one.set_pair_instrument_pose(np.eye(4))
    assert (
        one.render_layers(one.arm.camera_pose(one.arm.home()), _camera()).pair_marker_mask is None
    )
    one.close()
    with pytest.raises(SimulationError, match="instruments must be 1 or 2"):
        LaparoscopeScene(LaparoscopeArm(), "A", instruments=3)
    env = gym.make(RECOVER, instruments=2)
    _, info = env.reset(seed=0, options={"features": TARGET_PAIR})
    u = env.unwrapped
    out = u._scene.render_layers(u.arm.camera_pose(u._q), u.camera)
    assert out.marker_mask.any() and out.pair_marker_mask.any()
    assert not (out.marker_mask & out.pair_marker_mask).any()
    ys, xs = np.nonzero(out.pair_marker_mask)
    right = info["instruments"][1]["marker_center_px"]
    np.testing.assert_allclose([xs.mean(), ys.mean()], right, atol=1e-9)  # its moments
    env.close()


def _camera():
    from lapctl.camera import CameraIntrinsics

    return CameraIntrinsics(64, 64)
