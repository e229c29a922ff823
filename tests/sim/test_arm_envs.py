"""The envs on every arm and scope: arm=, scope_angle_deg=, roll=, the horizon error."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env

import lapctl  # noqa: F401  (registers the envs)
from lapctl.errors import ConfigurationError
from lapctl.kinematics import (
    ARM_NAMES,
    CONTINUOUS_JOINTS,
    CONTINUOUS_JOINTS_ROLL,
    HORIZON_BOUND_DEG,
    STEP_LIMITS,
    STEP_LIMITS_ROLL,
    STEP_ROLL_RAD,
    LaparoscopeArm,
    SerialArm,
)
from lapctl.policies.ibvs.controller import IBVSController
from lapctl.policies.ibvs.feature_source import OracleFeatureSource
from lapctl.sim.envs import LapRecoverEnv, LapTrackEnv
from lapctl.sim.reward import HORIZON_WEIGHT
from lapctl.task import HOLD_ACTION

SERIAL = [a for a in ARM_NAMES if a != "lapctl-8"]


class ScopeIBVS:
    """The IBVS-QP on an env's scope model, its action in the env's continuous order (roll 4th).

    (``IBVSPolicy`` maps three components; this maps the fourth too.)
    """

    def __init__(self, env):
        u = env.unwrapped
        self.joints = np.array(CONTINUOUS_JOINTS_ROLL if u.roll else CONTINUOUS_JOINTS)
        self.scale = STEP_LIMITS_ROLL[self.joints]
        self.ctrl = IBVSController(
            u.arm, step_limits=STEP_LIMITS_ROLL if u.roll else STEP_LIMITS, intrinsics=u.camera
        )
        self.source = OracleFeatureSource()

    def reset(self, seed=None):
        self.source.reset()

    def act(self, obs, info):
        est = self.source.read(obs, info)
        if not est.found:
            return np.zeros(len(self.joints), np.float32)
        sol = self.ctrl.solve(info["q"], est.features, info["target_features"])
        return np.clip(sol.dq[self.joints] / self.scale, -1, 1).astype(np.float32)


@pytest.mark.parametrize("arm", ARM_NAMES)
@pytest.mark.parametrize("angle", [0, 30])
@pytest.mark.parametrize("env_cls", [LapRecoverEnv, LapTrackEnv])
def test_every_arm_and_scope_resets_and_steps(arm, angle, env_cls):
    env = env_cls(arm=arm, scope_angle_deg=angle, image_size=64, max_steps=6)
    assert env.roll == (angle != 0)
    assert isinstance(env.arm, LaparoscopeArm) and env.arm.scope_angle_deg == angle
    assert (env.robot is env.arm) == (arm == "lapctl-8")
    obs, info = env.reset(seed=1)
    assert obs.shape == (64, 64, 3)
    assert info["q"].shape == (4,) and info["arm_q"].shape == (env.robot.n_active,)
    assert abs(info["horizon_error_deg"]) < 1e-3  # home
    env.action_space.seed(1)
    for _ in range(6):
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        assert np.isfinite(r)
        T_robot = env.robot.camera_pose(info["arm_q"])
        T_scope = env.arm.camera_pose(info["q"])
        assert np.abs(T_robot[:3, 3] - T_scope[:3, 3]).max() < 1e-4
        assert np.abs(T_robot[:3, :3] - T_scope[:3, :3]).max() < 1e-4
        assert env.robot.within_limits(info["arm_q"])
        assert info["rcm_error"] < 5e-4
        if term or trunc:
            break
    env.close()


def test_serial_arm_env_passes_the_env_checker():
    env = gym.make(
        "lapctl/LapRecover-v0",
        arm="lbr-iiwa",
        scope_angle_deg=30,
        action_mode="continuous",
        image_size=64,
        max_steps=6,
    )
    assert env.action_space.shape == (4,)
    gym_check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_defaults_keep_the_paper_spaces():
    env = LapTrackEnv(image_size=64)
    assert env.arm is env.robot and not env.roll
    assert env.action_space.n == 7 and env._action_map.names[HOLD_ACTION] == "hold"
    env.close()
    env = LapRecoverEnv(image_size=64, action_mode="continuous")
    assert env.action_space.shape == (3,)
    env.close()


@pytest.mark.parametrize("arm", SERIAL)
def test_software_rcm_over_an_ibvs_episode(arm):
    env = LapRecoverEnv(
        arm=arm, scope_angle_deg=0, image_size=64, action_mode="continuous", max_steps=40
    )
    policy = ScopeIBVS(env)
    errors, successes = [], 0
    for seed in (0, 1):
        obs, info = env.reset(seed=seed)
        errors.append(info["rcm_error"])
        while True:
            obs, _, term, trunc, info = env.step(policy.act(obs, info))
            errors.append(info["rcm_error"])
            assert env.robot.within_limits(info["arm_q"])
            if term or trunc:
                successes += bool(info["success"])
                break
    env.close()
    assert successes == 2
    assert max(errors) <= 5e-4 and np.mean(errors) <= 1e-4


def test_roll_actions_step_the_roll_and_turn_an_oblique_view():
    env = LapRecoverEnv(arm="lapctl-8", scope_angle_deg=30, image_size=64)
    names = env._action_map.names
    assert names[6:] == ("roll+", "roll-") and env.action_space.n == 8
    obs0, info0 = env.reset(seed=2)
    z0 = env.arm.camera_pose(info0["q"])[:3, 2]
    obs, _, _, _, info = env.step(names.index("roll+"))
    assert info["q"][2] - info0["q"][2] == pytest.approx(STEP_ROLL_RAD)
    z1 = env.arm.camera_pose(info["q"])[:3, 2]
    assert np.degrees(np.arccos(np.clip(z0 @ z1, -1, 1))) > 1.0  # the view direction turned
    assert not np.array_equal(obs, obs0)
    obs, _, _, _, info = env.step(names.index("roll-"))
    assert info["q"][2] == pytest.approx(info0["q"][2])
    env.close()
    track = LapTrackEnv(scope_angle_deg=30, image_size=64)
    assert track._action_map.names[6:] == ("hold", "roll+", "roll-")
    track.close()


@pytest.mark.parametrize("arm", ["lapctl-8", "panda"])
def test_horizon_error_of_one_roll_step_on_a_straight_scope(arm):
    env = LapRecoverEnv(arm=arm, scope_angle_deg=0, roll=True, image_size=64)
    assert env.action_space.n == 8
    _, info = env.reset(seed=0)
    assert info["horizon_error_deg"] == pytest.approx(0.0, abs=1e-3)
    _, r_roll, _, _, info = env.step(6)  # roll+
    assert info["horizon_error_deg"] == pytest.approx(-5.0, abs=1e-3)
    # the reward pays the horizon penalty (the shaped term did not change: the marker
    # turned about the image centre)
    _, _, _, _, info = env.step(7)  # roll-
    assert info["horizon_error_deg"] == pytest.approx(0.0, abs=1e-3)
    _, _, _, _, info = env.step(7)
    assert info["horizon_error_deg"] == pytest.approx(5.0, abs=1e-3)
    env.close()


def test_horizon_penalty_only_with_roll():
    rewards = {}
    for roll in (False, True):
        env = LapRecoverEnv(scope_angle_deg=0, roll=roll, image_size=64, action_mode="continuous")
        env.reset(seed=4)
        a = np.zeros(env.action_space.shape, np.float32)
        if roll:
            a[3] = 1.0  # roll +5 deg: the horizon -5 deg
        _, r, _, _, info = env.step(a)
        rewards[roll] = (r, info)
        env.close()
    (r0, i0), (r1, i1) = rewards[False], rewards[True]
    assert i0["horizon_error_deg"] == pytest.approx(0.0, abs=1e-9)
    # the marker's features turn with the image, so the shaped term changes a little;
    # the reward of the rolled step is that term less the penalty
    from lapctl.sim.reward import shaped_reward

    base = shaped_reward(i1["features"], LapRecoverEnv().task)
    assert r1 == pytest.approx(base - HORIZON_WEIGHT * 5.0 / HORIZON_BOUND_DEG, abs=1e-6)
    assert r0 == pytest.approx(shaped_reward(i0["features"], LapRecoverEnv().task))


def test_ibvs_keeps_the_horizon_on_an_oblique_scope_with_roll():
    env = LapRecoverEnv(scope_angle_deg=30, image_size=64, action_mode="continuous", max_steps=40)
    assert env.roll
    policy = ScopeIBVS(env)
    worst, successes = 0.0, 0
    for seed in range(6):
        obs, info = env.reset(seed=seed)
        while True:
            obs, _, term, trunc, info = env.step(policy.act(obs, info))
            worst = max(worst, abs(info["horizon_error_deg"]))
            if term or trunc:
                successes += bool(info["success"])
                break
    env.close()
    assert worst <= HORIZON_BOUND_DEG + 0.5  # the linearised row: second-order overshoot
    assert successes == 6


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"arm": "ur5"}, "unknown arm 'ur5'"),
        ({"arm": 3}, "unknown arm 3"),
        ({"scope_angle_deg": 20}, "scope_angle_deg must be one of 0, 30, 45"),
        ({"roll": "yes"}, "roll must be true, false or None"),
        ({"roll": 1}, "roll must be true, false or None"),
    ],
)
def test_bad_arm_arguments(kwargs, message):
    with pytest.raises(ConfigurationError, match=message):
        LapRecoverEnv(image_size=64, **kwargs)
    with pytest.raises(ConfigurationError, match=message):
        gym.make("lapctl/LapTrack-v0", image_size=64, **kwargs)


def test_serial_arm_is_the_scene_arm():
    env = LapRecoverEnv(arm="panda", image_size=64)
    assert isinstance(env.robot, SerialArm) and env._scene.arm is env.robot
    assert env.arm is env.robot.scope_reference
    env.close()


@pytest.mark.parametrize("angle", [0, 30])
def test_serial_arm_left_undrawn_gives_the_same_frames(angle):
    from lapctl.sim.scene import LaparoscopeScene

    env = LapRecoverEnv(arm="panda", scope_angle_deg=angle, image_size=64, max_steps=8)
    assert not env._scene.draw_arm
    drawn = LaparoscopeScene(env.robot, "A", draw_arm=True)
    try:
        env.reset(seed=3)
        drawn.set_instrument_pose(env._T_instrument)
        env.action_space.seed(3)
        for _ in range(8):
            obs, _, term, trunc, info = env.step(env.action_space.sample())
            drawn.set_q(info["arm_q"])
            frame, _ = drawn.render(env.robot.camera_pose(info["arm_q"]), env.render_camera)
            np.testing.assert_array_equal(frame, obs)
            if term or trunc:
                break
    finally:
        drawn.close()
        env.close()


def test_scenario_d_gives_the_follower_the_cavity():
    from lapctl.task import make_env

    env = make_env("recover", scenario="D", image_size=64, max_steps=6, arm="lbr-iiwa")
    try:
        obs, info = env.reset(seed=3)
        cm = env.unwrapped._follower.collision
        assert not cm.tissue_is_plane  # the rows see the cavity, not the plane z = 0
        cavity = env.unwrapped._scene.cavity
        x, y = 0.01, -0.02  # a point of the floor under the scope
        assert cm.tissue is cavity  # and the rows read its table (1 mm, bilinear)
        assert float(cm._rows_tissue.height_m(x, y)) == pytest.approx(
            float(cavity.height_m(x, y)), abs=2e-4
        )
        for a in (5, 5, 0, 2):  # insertion in twice, then pan and tilt
            obs, _, term, trunc, info = env.step(a)
            assert info["clearance_arm_tissue_m"] > 0 and info["rcm_error"] < 5e-4
            if term or trunc:
                break
    finally:
        env.close()
    plain = make_env("recover", scenario="A", image_size=64, arm="lbr-iiwa")
    try:
        assert plain.unwrapped._follower.collision.tissue_is_plane
    finally:
        plain.close()
