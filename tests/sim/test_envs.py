import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env

import lapctl  # noqa: F401  (registers the envs)
from lapctl.camera import CameraIntrinsics
from lapctl.errors import ActionError, ConfigurationError, LapctlError, SimulationError
from lapctl.task import HOLD_ACTION

IDS = ["lapctl/LapRecover-v0", "lapctl/LapTrack-v0"]


@pytest.mark.parametrize("env_id", IDS)
@pytest.mark.parametrize("scenario", ["A", "B", "C"])
@pytest.mark.parametrize("action_mode", ["discrete", "continuous"])
def test_both_env_checkers(env_id, scenario, action_mode):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make(env_id, scenario=scenario, action_mode=action_mode, image_size=64, max_steps=8)
    gym_check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(env.unwrapped, warn=True)
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_determinism_rollout(env_id):
    def rollout(seed):
        env = gym.make(env_id, scenario="B", max_steps=12)
        obs, info = env.reset(seed=seed)
        env.action_space.seed(seed)
        frames, rewards, feats = [obs], [], [info["features"]]
        for _ in range(12):
            obs, r, term, trunc, info = env.step(env.action_space.sample())
            frames.append(obs)
            rewards.append(r)
            feats.append(info["features"])
            if term or trunc:
                break
        env.close()
        return np.array(frames), np.array(rewards), np.array(feats)

    a, b, c = rollout(3), rollout(3), rollout(4)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    np.testing.assert_array_equal(a[2], b[2])
    assert not np.array_equal(a[0][0], c[0][0])


def test_observation_contract_and_info():
    env = gym.make("lapctl/LapRecover-v0")
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.uint8 and obs.shape == (128, 128, 3)
    for key in ("features", "q", "rcm_error", "in_tolerance", "out_of_bounds"):
        assert key in info
    assert info["features"].shape == (3,)
    assert not info["in_tolerance"] and not info["out_of_bounds"]  # start state rule
    assert info["rcm_error"] < 1e-9
    env.close()


def test_start_states_outside_tolerance_inside_failure_box():
    env = gym.make("lapctl/LapRecover-v0", image_size=64)
    spec = env.unwrapped.task
    for seed in range(25):
        _, info = env.reset(seed=seed)
        assert not spec.in_tolerance(info["features"])
        assert not spec.out_of_bounds(info["features"])
        assert info["world_T_instrument"][2, 3] > 0.0  # tool tip above the tissue
    env.close()


def test_success_terminates_with_plus_three():
    env = gym.make("lapctl/LapRecover-v0")
    _, info = env.reset(seed=0, options={"features": (0.0, 0.0, 0.115)})
    assert not info["in_tolerance"] and info["features"][2] < 0.12  # too small: too far
    _, r, term, trunc, info_in = env.step(4)  # insert 10 mm: the marker grows into tolerance
    assert (
        info_in["in_tolerance"] and r == 3.0 and term and not trunc and info_in["success"] is True
    )
    env.reset(seed=0, options={"features": (0.0, 0.0, 0.115)})
    _, r, term, _, info_out = env.step(5)  # retract: smaller still, penalised, goes on
    assert not term and -1.0 <= r < 0.0 and info_out["features"][2] < info["features"][2]
    env.close()


def test_reward_agrees_with_the_boxes_for_every_action():
    env = gym.make("lapctl/LapRecover-v0")
    for a in range(6):
        env.reset(seed=0, options={"features": (0.16, 0.0, 0.15)})
        _, r, term, _, info = env.step(a)
        assert (r == 3.0) == (info["in_tolerance"] and term)
        if not info["in_tolerance"]:
            assert not term and -1.0 <= r <= 0.0
    env.close()


def test_failure_terminates_with_minus_three():
    env = gym.make("lapctl/LapRecover-v0")
    env.reset(seed=0, options={"features": (0.86, 0.0, 0.15)})
    results = []
    for a in range(4):
        env.reset(seed=0, options={"features": (0.86, 0.0, 0.15)})
        _, r, term, _, info = env.step(a)
        results.append((r, term, info["out_of_bounds"]))
    assert any(r == -3.0 and term and oob for r, term, oob in results)
    env.close()


def test_truncation_at_step_limit():
    env = gym.make("lapctl/LapRecover-v0", max_steps=3)
    env.reset(seed=1, options={"features": (0.5, 0.5, 0.15)})
    trunc = False
    for i in range(3):
        # small lateral moves back and forth: stays far from tolerance and from failure
        _, _, term, trunc, info = env.step(0 if i % 2 == 0 else 1)
        assert not term
    assert trunc and info["success"] is False
    env.close()


def test_track_hold_and_success_at_the_end():
    env = gym.make("lapctl/LapTrack-v0", trajectory="line", max_steps=5)
    assert env.action_space.n == 7
    _, info0 = env.reset(seed=2)
    assert info0["in_tolerance"]
    for _ in range(5):
        _, r, term, trunc, info = env.step(HOLD_ACTION)
        np.testing.assert_array_equal(info["q"], info0["q"])
    assert trunc and not term and info["success"] is True
    env.close()


@pytest.mark.parametrize("trajectory", ["random", "line", "curve"])
def test_track_instrument_moves(trajectory):
    env = gym.make("lapctl/LapTrack-v0", trajectory=trajectory, max_steps=30)
    _, info = env.reset(seed=5)
    p0 = info["world_T_instrument"][:3, 3]
    for _ in range(30):
        _, _, term, trunc, info = env.step(HOLD_ACTION)
        if term or trunc:
            break
    moved = np.linalg.norm(info["world_T_instrument"][:3, 3] - p0)
    assert 0.002 < moved < 0.05
    env.close()


@pytest.mark.parametrize(
    "mode,bad",
    [
        ("discrete", 6),
        ("discrete", -1),
        ("discrete", 1.5),
        ("discrete", "a"),
        ("continuous", [2.0, 0, 0]),
        ("continuous", [np.nan, 0, 0]),
        ("continuous", [0.0, 0.0]),
        ("continuous", None),
    ],
)
def test_actions_outside_the_space_raise(mode, bad):
    env = gym.make("lapctl/LapRecover-v0", action_mode=mode, image_size=32)
    env.reset(seed=0)
    with pytest.raises(ActionError):
        env.step(bad)
    env.close()


def test_continuous_action_scaling():
    env = gym.make("lapctl/LapRecover-v0", action_mode="continuous", image_size=32)
    _, info0 = env.reset(seed=0, options={"features": (0.5, 0.5, 0.15)})
    _, _, _, _, info = env.step(np.array([0.5, -1.0, 1.0], dtype=np.float32))
    dq = info["q"] - info0["q"]
    np.testing.assert_allclose(dq, [np.deg2rad(1.0), -np.deg2rad(2.0), 0.0, 0.01], atol=1e-12)
    env.close()


@pytest.mark.parametrize(
    "kwargs",
    [
        {"scenario": "E"},
        {"action_mode": "joint"},
        {"image_size": 3},
        {"max_steps": 0},
        {"renderer": "vulkan"},
        {"trajectory": "zigzag"},
        {"render_mode": "depth_array"},
    ],
)
# gym.make warns about an unknown render mode before the env refuses it
@pytest.mark.filterwarnings("ignore:.*render_mode='depth_array':UserWarning")
def test_bad_config(kwargs):
    env_id = "lapctl/LapTrack-v0" if "trajectory" in kwargs else "lapctl/LapRecover-v0"
    with pytest.raises(ConfigurationError):
        gym.make(env_id, **kwargs)


def test_closed_env_and_step_before_reset():
    env = gym.make("lapctl/LapTrack-v0", image_size=32).unwrapped
    with pytest.raises(LapctlError):
        env.step(0)
    env.reset(seed=0)
    env.close()
    with pytest.raises(SimulationError):
        env.step(0)


def test_step_before_reset_on_the_env_class_itself_moves_nothing():
    from lapctl.sim.envs import LapRecoverEnv

    env = LapRecoverEnv(image_size=32)
    q0 = env._q.copy()
    with pytest.raises(SimulationError, match="call reset"):
        env.step(0)
    np.testing.assert_array_equal(env._q, q0)  # the arm did not move
    env.close()


@pytest.mark.parametrize(
    "env_id, options, message",
    [
        ("lapctl/LapRecover-v0", {"features": (5.0, 5.0, 0.15)}, "outside the failure box"),
        ("lapctl/LapRecover-v0", {"features": (0.0, 0.0, 1e9)}, "outside the failure box"),
        ("lapctl/LapRecover-v0", {"features": (0.0, 0.0, 1e-9)}, "outside the failure box"),
        ("lapctl/LapRecover-v0", {"feature": (0.1, 0.0, 0.15)}, "unknown reset option"),
        ("lapctl/LapRecover-v0", [("features", (0.1, 0.0, 0.15))], "must be a dict"),
        ("lapctl/LapTrack-v0", {"features": (float("nan"), 0.0, 0.15)}, "takes none"),
    ],
)
def test_bad_reset_options_are_refused(env_id, options, message):
    env = gym.make(env_id, image_size=32).unwrapped
    with pytest.raises(ConfigurationError, match=message):
        env.reset(seed=0, options=options)
    for seed in (-1, "x", 1.5, True):
        with pytest.raises(ConfigurationError, match="seed"):
            env.reset(seed=seed)
    env.reset(seed=np.int64(3))  # a numpy integer is a seed
    env.close()


def test_unknown_env_options_are_configuration_errors():
    for env_id in ("lapctl/LapRecover-v0", "lapctl/LapTrack-v0"):
        with pytest.raises(ConfigurationError, match="unknown env option.*bogus"):
            gym.make(env_id, image_size=32, bogus=1)
    with pytest.raises(ConfigurationError, match="terminate_on_success"):
        gym.make("lapctl/LapRecover-v0", image_size=32, terminate_on_success="no")


def test_bad_render_size_and_fov_are_refused():
    for kwargs in ({"render_size": "abc"}, {"render_size": 100.7}, {"render_size": 8}):
        with pytest.raises(ConfigurationError, match="render_size"):
            gym.make("lapctl/LapRecover-v0", image_size=32, **kwargs)
    with pytest.raises(ConfigurationError, match="fov_y_deg"):
        gym.make("lapctl/LapRecover-v0", image_size=32, fov_y_deg="a")
    # D's lens cannot be inverted over so wide a view: refused when the env is made,
    # not at its first reset (it was a SimulationError there)
    with pytest.raises(ConfigurationError, match="cannot be inverted .* 120 degree"):
        gym.make("lapctl/LapRecover-v0", scenario="D", image_size=32, fov_y_deg=120)
    # randomised, each episode draws its own field of view: the ranges are what is checked
    gym.make("lapctl/LapRecover-v0", scenario="D", image_size=32, fov_y_deg=120, randomize=True)
    from lapctl.sim.appearance import AppearanceRanges

    with pytest.raises(ConfigurationError, match="cannot be inverted over a square image"):
        AppearanceRanges(lens_k1=(-0.12, -0.12), lens_k2=(0.01, 0.01), fov_y_deg=(120, 120))


def test_envs_in_one_process_do_not_share_state():
    a = gym.make("lapctl/LapRecover-v0", image_size=64)
    b = gym.make("lapctl/LapRecover-v0", image_size=64)
    oa, _ = a.reset(seed=1)
    b.reset(seed=2)
    for _ in range(3):
        b.step(0)
    oa2 = a.unwrapped._observe()
    np.testing.assert_array_equal(oa, oa2)
    a.close()
    b.close()


def test_scenarios_look_as_documented():
    import cv2

    def green_fraction(img):
        hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV)
        return float(((hsv[..., 0] > 40) & (hsv[..., 0] < 80) & (hsv[..., 1] > 100)).mean())

    frames = {}
    for sc in "ABC":
        env = gym.make("lapctl/LapRecover-v0", scenario=sc)
        frames[sc], _ = env.reset(seed=0)
        env.close()
    assert green_fraction(frames["A"]) > 0.005
    assert green_fraction(frames["B"]) > 0.005
    assert green_fraction(frames["C"]) == 0.0  # the marker is removed

    # B is textured: far more fine detail (neighbour differences) than the plain scene A
    def detail(img):
        return float(np.abs(np.diff(img.astype(float), axis=1)).mean())

    assert detail(frames["B"]) > 2 * detail(frames["A"])


def test_render_size_option_resizes():
    env = gym.make("lapctl/LapRecover-v0", image_size=128, render_size=512, render_mode="rgb_array")
    obs, info = env.reset(seed=0)
    assert obs.shape == (128, 128, 3)
    assert env.render().shape == (128, 128, 3)
    env.close()


def test_render_size_keeps_the_ground_truth_in_observation_pixels():
    # rendered at 512 px and shown at 128 px, the ground truth is the same marker as at
    # 128 px: its visible moments (not the projection, as a 16x area threshold made it)
    # and its centre and major axis in the observation's pixels, not the render's
    start = {"features": (0.05, -0.04, 0.15)}
    infos = []
    for render_size in (None, 512):
        env = gym.make("lapctl/LapRecover-v0", render_size=render_size)
        infos.append(env.reset(seed=0, options=start)[1])
        env.close()
    base, big = infos
    assert base["features_source"] == big["features_source"] == "visible"
    np.testing.assert_allclose(big["marker_center_px"], base["marker_center_px"], atol=0.5)
    assert big["marker_major_px"] == pytest.approx(base["marker_major_px"], rel=0.05)
    np.testing.assert_allclose(big["features"], base["features"], atol=0.01)


def test_projected_ground_truth_is_in_observation_pixels():
    from lapctl.sim.projection import ProjectedMarker, marker_ground_truth

    cam = CameraIntrinsics()
    big = cam.scaled(4 * cam.width, 4 * cam.height)
    projected = ProjectedMarker(np.zeros(3), np.array([255.5, 255.5]), 40.0, 30.0, 0.1, True)
    _, centre, major, source = marker_ground_truth(
        projected, np.zeros((big.height, big.width), bool), big, cam
    )
    assert source == "projected"
    np.testing.assert_allclose(centre, [63.5, 63.5])
    assert major == pytest.approx(10.0)
    # at the observation's own size the projection's values come back exactly
    at = ProjectedMarker(np.zeros(3), np.array([0.1, 127.3]), 40.0, 30.0, 0.1, True)
    _, centre, major, _ = marker_ground_truth(at, np.zeros((128, 128), bool), cam, cam)
    assert centre.tolist() == [0.1, 127.3] and major == 40.0


def test_recover_without_termination_on_success_keeps_going():
    env = gym.make("lapctl/LapRecover-v0", terminate_on_success=False, max_steps=3)
    _, info = env.reset(seed=0, options={"features": (0.0, 0.0, 0.115)})
    _, r, term, trunc, info = env.step(4)
    assert info["in_tolerance"] and r == 3.0 and not term and not trunc
    _, r, term, trunc, info = env.step(5)
    assert not term and not trunc and r < 0
    _, r, term, trunc, info = env.step(4)
    assert trunc and info["success"] is True
    env.close()


def test_recover_has_no_trajectory_and_nan_start_features_are_refused():
    with pytest.raises(ConfigurationError, match="no trajectory"):
        gym.make("lapctl/LapRecover-v0", trajectory="line")
    env = gym.make("lapctl/LapRecover-v0", image_size=32)
    with pytest.raises(ConfigurationError, match="finite"):
        env.reset(seed=0, options={"features": (np.nan, 0.0, 0.15)})
    env.close()


def test_scenario_b_textures_are_loaded_once_and_reused():
    env = gym.make("lapctl/LapRecover-v0", scenario="B", image_size=32)
    for s in range(30):
        env.reset(seed=s)
    assert 1 <= len(env.unwrapped._scene._textures) <= 8
    env.close()


@pytest.mark.parametrize(("env_id", "steps"), [(IDS[0], 60), (IDS[1], 150)])
def test_registered_with_the_time_limit_the_env_keeps(env_id, steps):
    spec = gym.spec(env_id)
    assert spec.max_episode_steps == steps
    env = gym.make(env_id, image_size=32)
    assert env.unwrapped.max_steps == steps  # the env truncates at the same step
    assert env.spec is not None and env.spec.max_episode_steps == steps
    env.close()


def test_time_limit_and_env_truncate_at_the_same_step_with_the_same_info():
    env = gym.make("lapctl/LapRecover-v0", image_size=32)
    assert isinstance(env, gym.wrappers.TimeLimit)
    env.reset(seed=1, options={"features": (0.5, 0.5, 0.15)})
    for i in range(60):
        _, _, term, trunc, info = env.step(0 if i % 2 == 0 else 1)
        assert not term
        assert trunc == (i == 59), i
        assert env.unwrapped._steps == i + 1
    assert info["success"] is False and info["step"] == 60
    env.close()


def test_a_shorter_custom_max_steps_still_ends_the_episode():
    env = gym.make("lapctl/LapTrack-v0", image_size=32, trajectory="line", max_steps=4)
    env.reset(seed=0)
    truncs = [env.step(HOLD_ACTION)[3] for _ in range(4)]
    assert truncs == [False, False, False, True]
    env.close()
