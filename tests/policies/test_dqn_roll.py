"""The DQN on other arms, oblique scopes and roll: config, old models, a tiny run, the refusal."""

from __future__ import annotations

import json

import pytest
import torch

from lapctl.cli import main
from lapctl.errors import ConfigurationError
from lapctl.evaluation.episode import run_episode
from lapctl.kinematics import LaparoscopeArm
from lapctl.policies.dqn.checkpoint import load_model, load_training_state, save_model
from lapctl.policies.dqn.config import DQNConfig
from lapctl.policies.dqn.network import QMoveNetwork
from lapctl.policies.dqn.policy import DEFAULT_MODEL_PATH, DQNController
from lapctl.policies.dqn.trainer import read_log
from lapctl.task import make_env


def test_config_round_trip_and_action_counts() -> None:
    cfg = DQNConfig.from_preset("improved", arm="lbr-iiwa", scope_angle_deg=30, roll=True)
    assert DQNConfig.from_json(cfg.to_json()) == cfg
    assert (cfg.arm, cfg.scope_angle_deg, cfg.roll) == ("lbr-iiwa", 30, True)
    assert cfg.n_actions == 8
    assert cfg.with_overrides(task="track").n_actions == 9
    assert DQNConfig().n_actions == 6 and DQNConfig(task="track").n_actions == 7
    # the defaults are today's: lapctl-8, a 0 degree scope, no roll
    assert (DQNConfig().arm, DQNConfig().scope_angle_deg, DQNConfig().roll) == (
        "lapctl-8",
        0,
        False,
    )
    # an oblique scope without roll keeps the six actions (roll is never implied)
    assert DQNConfig(scope_angle_deg=45).n_actions == 6


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("arm", "ur5", "unknown arm 'ur5'"),
        ("arm", 3, "arm must be an arm's name"),
        ("scope_angle_deg", 20, "scope_angle_deg must be one of 0, 30, 45"),
        ("scope_angle_deg", 30.0, "scope_angle_deg must be an integer"),
        ("scope_angle_deg", True, "scope_angle_deg must be an integer"),
        ("roll", "yes", "roll must be true or false"),
    ],
)
def test_bad_arm_scope_or_roll_is_refused(field: str, value: object, message: str) -> None:
    with pytest.raises(ConfigurationError, match=message):
        DQNConfig(**{field: value})


def test_a_model_saved_before_the_fields_loads_with_the_defaults(tmp_path) -> None:
    shipped = load_model(DEFAULT_MODEL_PATH)  # written before arm, scope and roll existed
    assert "scope_angle_deg" not in shipped.metadata["config"]
    assert shipped.config is not None
    assert (shipped.config.arm, shipped.config.scope_angle_deg, shipped.config.roll) == (
        "lapctl-8",
        0,
        False,
    )
    # a freshly saved default model with the new fields taken out of its stored config
    net = QMoveNetwork(7, 32)
    path = save_model(tmp_path / "m.safetensors", net, DQNConfig(task="track", image_size=32))
    from safetensors.torch import load_file, save_file

    meta = load_model(path).metadata
    stored = json.loads(meta["config"])
    for k in ("arm", "scope_angle_deg", "roll"):
        del stored[k]
    old = tmp_path / "old.safetensors"
    save_file(load_file(path), old, metadata={**meta, "config": json.dumps(stored)})
    loaded = load_model(old)
    assert loaded.config == DQNConfig(task="track", image_size=32)


def test_a_tiny_run_on_the_iiwa_with_a_rolling_30_degree_scope(tmp_path, tiny_train) -> None:
    threads = torch.get_num_threads()
    out = tmp_path / "run"
    try:
        hardware = ["--set", "arm=lbr-iiwa", "--set", "scope_angle_deg=30", "--set", "roll=true"]
        assert tiny_train(out, *hardware) == 0
        resume = ["train", "--resume", "--episodes", "3", "--no-progress", "--out", str(out)]
        assert main(resume) == 0  # the resumed run keeps its arm, scope and roll
    finally:
        torch.set_num_threads(threads)
    state = load_training_state(out / "checkpoint.pt")
    cfg = DQNConfig.from_json(state["config"])
    assert (cfg.arm, cfg.scope_angle_deg, cfg.roll, cfg.n_actions) == ("lbr-iiwa", 30, True, 8)
    assert state["counters"]["episode"] == 3 and len(read_log(out / "log.csv")) == 3
    card = json.loads((out / "model.json").read_text())
    assert "--set 'arm=\"lbr-iiwa\"'" in card["command"] and "--set roll=true" in card["command"]
    env = make_env("recover", "A", image_size=32, max_steps=6, arm="lbr-iiwa", scope_angle_deg=30)
    try:
        assert env.action_space.n == 8  # roll is on by default for an oblique scope
        for path in (out / "checkpoint.pt", out / "model.safetensors"):
            dqn = DQNController(path, num_threads=1)
            assert dqn.n_actions == 8 and dqn.action_names[6:] == ("roll+", "roll-")
            dqn.check_env(env)
            r = run_episode(env, dqn, seed=0, task="recover")
            assert 1 <= r.steps <= 6 and r.max_rcm_error_m < 5e-4
            obs, info = env.reset(seed=1)
            assert 0 <= dqn.act(obs, info) < 8
    finally:
        env.close()
        torch.set_num_threads(threads)


def _controller(tmp_path, **cfg: object) -> DQNController:
    config = DQNConfig(image_size=32, **cfg)  # type: ignore[arg-type]
    net = QMoveNetwork(config.n_actions, 32)
    return DQNController(save_model(tmp_path / "m.safetensors", net, config), num_threads=1)


@pytest.mark.parametrize(
    "cfg, env_kwargs, n_env",
    [
        (dict(roll=True), dict(roll=False), 6),  # roll outputs the env does not have
        (dict(), dict(roll=True), 8),  # the env's roll actions the network lacks
        (dict(roll=True), dict(task="track", roll=True), 9),  # roll at 6-7, the env's hold at 6
        (dict(task="track"), dict(), 6),  # a hold output the recovery env lacks
    ],
)
def test_a_network_refuses_an_env_with_other_actions(tmp_path, cfg, env_kwargs, n_env) -> None:
    dqn = _controller(tmp_path, **cfg)
    task = env_kwargs.pop("task", "recover")
    env = make_env(task, "A", image_size=32, max_steps=2, **env_kwargs)
    try:
        assert env.action_space.n == n_env
        message = f"{dqn.n_actions} action outputs .*this env .* has {n_env} actions"
        with pytest.raises(ConfigurationError, match=message):
            dqn.check_env(env)
        with pytest.raises(ConfigurationError, match=message):
            run_episode(env, dqn, seed=0, task=task)
    finally:
        env.close()


@pytest.mark.parametrize(
    "cfg, task, env_kwargs",
    [
        (dict(), "track", dict()),  # the paper's six in tracking: hold left to the caller
        (dict(task="track", roll=True), "track", dict(roll=True)),
        (dict(roll=True), "recover", dict(scope_angle_deg=30)),
    ],
)
def test_a_network_plays_an_env_with_its_actions(tmp_path, cfg, task, env_kwargs) -> None:
    dqn = _controller(tmp_path, **cfg)
    env = make_env(task, "A", image_size=32, max_steps=2, **env_kwargs)
    try:
        dqn.check_env(env)
    finally:
        env.close()


def test_roll_actions_are_blocked_at_the_roll_limit(tmp_path) -> None:
    dqn = _controller(tmp_path, roll=True)
    arm = LaparoscopeArm()
    q = arm.home().copy()
    q[2] = arm.upper[2]
    assert 6 in dqn.blocked_actions(q) and 7 not in dqn.blocked_actions(q)
    q[2] = arm.lower[2]
    assert 7 in dqn.blocked_actions(q) and 6 not in dqn.blocked_actions(q)
