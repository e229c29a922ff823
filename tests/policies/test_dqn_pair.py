"""The DQN on two instruments: config, labels, a tiny pair run, and the refusal across counts."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
import torch

from lapctl.cli import main
from lapctl.errors import ConfigurationError
from lapctl.evaluation.controllers import build_controller, check_dqn_instruments
from lapctl.evaluation.episode import run_episode
from lapctl.policies.dqn.checkpoint import load_model, load_training_state, save_model
from lapctl.policies.dqn.config import DQNConfig
from lapctl.policies.dqn.labels import move_label
from lapctl.policies.dqn.network import QMoveNetwork
from lapctl.policies.dqn.policy import DEFAULT_MODEL_PATH, DQNController
from lapctl.task import make_env


def test_config_fields_defaults_and_round_trip() -> None:
    assert (DQNConfig().instruments, DQNConfig().focus) == (1, "midpoint")
    cfg = DQNConfig.from_preset("improved", instruments=2, focus="left", task="track")
    assert DQNConfig.from_json(cfg.to_json()) == cfg and cfg.n_actions == 7
    shipped = load_model(DEFAULT_MODEL_PATH)  # written before the fields existed
    assert "instruments" not in shipped.metadata["config"]
    assert (shipped.config.instruments, shipped.config.focus) == (1, "midpoint")


@pytest.mark.parametrize(
    "fields, message",
    [
        ({"instruments": 3}, "instruments must be 1 or 2 (tracked instruments), got 3"),
        ({"instruments": True}, "instruments must be 1 or 2"),
        ({"instruments": 2.0}, "instruments must be 1 or 2"),
        ({"instruments": 2, "focus": "both"}, "unknown focus 'both'; allowed: midpoint, left"),
        ({"focus": "left"}, "focus='left' chooses between two instruments; it needs instruments=2"),
        ({"instruments": 2, "hard_start_fraction": 0.2}, "hard_start_fraction is for one inst"),
    ],
)
def test_bad_instruments_or_focus_are_refused(fields: dict, message: str) -> None:
    with pytest.raises(ConfigurationError, match=re.escape(message)):
        DQNConfig(**fields)


def test_the_pair_labels_move_while_the_task_is_not_in_view() -> None:
    pair = {
        "features": [0.0, 0.0, 0.5],
        "target_features": [0.0, 0.0, 0.5],
        "tolerance": [0.2, 0.2, 0.2],
        "focus": "midpoint",
        "instruments": ({"visible": True}, {"visible": True}),
        "both_in_view": True,
    }
    assert move_label(pair) == 0  # the pair's features in tolerance, both seen
    assert move_label({**pair, "both_in_view": False}) == 1
    left = {
        **pair,
        "features": [0.0, 0.0, 0.15],
        "target_features": [0.0, 0.0, 0.15],
        "tolerance": [0.2, 0.2, 0.06],  # the paper's box (TaskSpec)
        "focus": "left",
        "both_in_view": False,
    }
    assert move_label(left) == 0  # the focused one in tolerance; the other need not be seen
    left["instruments"] = ({"visible": False}, {"visible": True})
    assert move_label(left) == 1


def test_a_tiny_pair_run_trains_and_its_model_plays_only_the_pair(tmp_path, tiny_train) -> None:
    threads = torch.get_num_threads()
    out = tmp_path / "run"
    try:
        assert tiny_train(out, "--instruments", "2") == 0
    finally:
        torch.set_num_threads(threads)
    state = load_training_state(out / "checkpoint.pt")
    cfg = DQNConfig.from_json(state["config"])
    assert (cfg.instruments, cfg.focus, cfg.n_actions) == (2, "midpoint", 6)
    assert state["counters"]["episode"] == 2
    card = json.loads((out / "model.json").read_text())
    assert "--instruments 2" in card["command"]
    model = out / "model.safetensors"
    pair_env = make_env("recover", "A", image_size=32, max_steps=3, instruments=2)
    one_env = make_env("recover", "A", image_size=32, max_steps=3)
    try:
        dqn = DQNController(model, num_threads=1)
        assert load_model(model).config.instruments == 2
        dqn.check_env(pair_env)
        r = run_episode(pair_env, dqn, seed=0, task="recover")
        assert 1 <= r.steps <= 3
        with pytest.raises(ConfigurationError, match="trained on two instruments .*one instrument"):
            dqn.check_env(one_env)
        with pytest.raises(ConfigurationError, match="trained on two instruments"):
            run_episode(one_env, dqn, seed=0, task="recover")
        shipped = DQNController(num_threads=1)
        with pytest.raises(ConfigurationError, match="trained on one instrument, but the env has"):
            shipped.check_env(pair_env)
    finally:
        pair_env.close()
        one_env.close()
        torch.set_num_threads(threads)
    # the bench's checks: the model for its cells, by its stored config
    check_dqn_instruments(model, 2)
    with pytest.raises(ConfigurationError, match="lapctl train --instruments 2 --focus left"):
        check_dqn_instruments(model, 2, "left")
    with pytest.raises(ConfigurationError, match="trained on two instruments"):
        check_dqn_instruments(model, 1)
    policy, mode = build_controller(
        "dqn", "recover", "A", dqn_model=model, env_options={"instruments": 2}
    )
    assert mode == "discrete" and isinstance(policy, DQNController)
    with pytest.raises(ConfigurationError, match="trained on two instruments"):
        build_controller("dqn", "recover", "A", dqn_model=model)


def test_a_pair_model_is_refused_on_a_one_instrument_bench(tmp_path, capsys) -> None:
    config = DQNConfig(image_size=128, instruments=2)
    model = save_model(tmp_path / "pair.safetensors", QMoveNetwork(6, 128), config)
    args = ["bench", "--controllers", "dqn", "--dqn-model", str(model), "--episodes", "1"]
    out = ["--quiet", "--out", str(tmp_path / "o")]
    assert main([*args, *out]) == 2
    assert "trained on two instruments (focus 'midpoint'), but the env has one" in (
        capsys.readouterr().err
    )
    assert not (tmp_path / "o").exists()
    # and on the pair's bench it is accepted (the plan is made; one tiny episode plays)
    pair = ["--instruments", "2", "--tasks", "recover", "--scenarios", "A", "--workers", "1"]
    assert main([*args, *pair, "--no-plots", *out]) == 0
    cells = json.loads((tmp_path / "o" / "results.json").read_text())
    assert [c["controller"] for c in cells] == ["dqn"] and np.isfinite(cells[0]["mean_steps"])
