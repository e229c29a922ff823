"""Training with appearance randomisation, DrQ's random shift and written-out scenario mixes."""

import argparse
import json

import gymnasium
import numpy as np
import pytest
import torch
import torch.nn.functional as F  # noqa: N812
from gymnasium import spaces
from safetensors import safe_open

from lapctl.cli import main
from lapctl.errors import ConfigurationError
from lapctl.policies.dqn import agent as agent_module
from lapctl.policies.dqn.agent import DQNAgent
from lapctl.policies.dqn.augment import draw_offsets, random_shift, shift_frames
from lapctl.policies.dqn.callbacks import EvalCallback
from lapctl.policies.dqn.checkpoint import load_model
from lapctl.policies.dqn.config import DQNConfig, draw_scenario, scenario_pool
from lapctl.policies.dqn.replay import ReplayBuffer
from lapctl.policies.dqn.trainer import Trainer, episode_seed, read_log

# --- the shift ---------------------------------------------------------------------------


def _reference(frames: torch.Tensor, offsets: torch.Tensor, pad: int) -> torch.Tensor:
    """Replicate-pad with F.pad, then crop at each offset (DrQ's definition, done slowly)."""
    h, w = frames.shape[1:3]
    x = frames.permute(0, 3, 1, 2).float()
    padded = F.pad(x, (pad, pad, pad, pad), mode="replicate")
    crops = [padded[i, :, oy : oy + h, ox : ox + w] for i, (oy, ox) in enumerate(offsets.tolist())]
    return torch.stack(crops).permute(0, 2, 3, 1).to(frames.dtype)


def test_a_known_frame_gives_its_known_crop():
    frame = torch.arange(16, dtype=torch.uint8).reshape(1, 4, 4, 1)
    out = shift_frames(frame, torch.tensor([[0, 2]]), pad=1)[0, ..., 0]
    # one row down (the top row repeated), one column left (the right column repeated)
    assert out.tolist() == [[1, 2, 3, 3], [1, 2, 3, 3], [5, 6, 7, 7], [9, 10, 11, 11]]
    assert torch.equal(shift_frames(frame, torch.tensor([[1, 1]]), pad=1), frame)  # the centre


def test_the_gather_is_pad_and_crop_for_every_offset():
    gen = torch.Generator().manual_seed(7)
    frames = torch.randint(0, 256, (6, 12, 10, 3), generator=gen, dtype=torch.uint8)
    for pad in (1, 2, 4):
        offsets = draw_offsets(6, pad, torch.Generator().manual_seed(pad))
        out = shift_frames(frames, offsets, pad)
        assert out.dtype == torch.uint8 and out.shape == frames.shape
        assert torch.equal(out, _reference(frames, offsets, pad))
    corners = torch.tensor([[0, 0], [0, 8], [8, 0], [8, 8], [4, 4], [3, 5]])
    assert torch.equal(shift_frames(frames, corners, 4), _reference(frames, corners, 4))


def test_a_fixed_generator_gives_its_known_offsets_each_frame_its_own():
    offsets = draw_offsets(64, 4, torch.Generator().manual_seed(0))
    again = draw_offsets(64, 4, torch.Generator().manual_seed(0))
    assert torch.equal(offsets, again) and offsets.dtype == torch.int64
    assert int(offsets.min()) >= 0 and int(offsets.max()) <= 8
    assert len({tuple(o) for o in offsets.tolist()}) > 20  # per frame, not one for the batch
    frames = torch.randint(0, 256, (64, 16, 16, 3), dtype=torch.uint8)
    shifted = random_shift(frames, 4, torch.Generator().manual_seed(0))
    assert torch.equal(shifted, shift_frames(frames, offsets, 4))


def test_shift_zero_is_the_identity_and_draws_nothing():
    frames = torch.randint(0, 256, (3, 8, 8, 3), dtype=torch.uint8)
    state = torch.get_rng_state()
    assert random_shift(frames, 0) is frames
    assert torch.equal(torch.get_rng_state(), state)
    assert torch.equal(shift_frames(frames, torch.zeros(3, 2, dtype=torch.int64), 0), frames)


@pytest.mark.parametrize(
    "frames, offsets, pad, needle",
    [
        (torch.zeros(2, 4, 4), torch.zeros(2, 2), 1, "(B, H, W, C)"),
        (torch.zeros(2, 4, 4, 3), torch.zeros(3, 2), 1, "offsets must be (2, 2)"),
        (torch.zeros(2, 4, 4, 3), torch.full((2, 2), 3), 1, "offsets must lie in [0, 2]"),
        (torch.zeros(2, 4, 4, 3), torch.zeros(2, 2), -1, "pad must be"),
    ],
)
def test_bad_shift_arguments_are_refused(frames, offsets, pad, needle):
    with pytest.raises(ConfigurationError) as err:
        shift_frames(frames, offsets, pad)
    assert needle in str(err.value)


def _batch(seed: int = 0):
    rng = np.random.default_rng(seed)
    buf = ReplayBuffer(64, (32, 32, 3))
    frame = rng.integers(0, 256, (32, 32, 3), dtype=np.uint8)
    buf.start_episode(frame, 1)
    for _ in range(40):
        buf.add(int(rng.integers(6)), -0.1, frame, False, False, 1)  # every frame the same
    return buf.sample(8, rng, 1, 0.9)


def test_the_update_shifts_obs_and_next_obs_independently(monkeypatch):
    calls = []

    def spy(frames, pad, generator=None):
        out = random_shift(frames, pad, generator)
        calls.append((frames.clone(), out.clone(), pad))
        return out

    monkeypatch.setattr(agent_module, "random_shift", spy)
    torch.manual_seed(0)
    cfg = DQNConfig.from_preset("improved", image_size=32, batch_size=8, augment_shift=4)
    agent = DQNAgent(cfg)
    batch = _batch()
    agent.update(batch)
    assert len(calls) == 2 and [c[2] for c in calls] == [4, 4]
    (obs_in, obs_out, _), (nxt_in, nxt_out, _) = calls
    assert torch.equal(obs_in, nxt_in)  # the same frames in ...
    assert not torch.equal(obs_out, nxt_out)  # ... shifted by draws of their own
    assert not torch.equal(obs_out, obs_in)
    calls.clear()
    agent.td_loss(batch)  # no update: never shifted
    agent.td_targets(batch)
    assert calls == []


def test_augment_shift_zero_updates_without_a_draw():
    torch.manual_seed(0)
    agent = DQNAgent(DQNConfig.from_preset("improved", image_size=32, batch_size=8))
    state = torch.get_rng_state()
    agent.update(_batch())
    assert torch.equal(torch.get_rng_state(), state)
    shifted = DQNAgent(
        DQNConfig.from_preset("improved", image_size=32, batch_size=8, augment_shift=2)
    )
    state = torch.get_rng_state()
    shifted.update(_batch())
    assert not torch.equal(torch.get_rng_state(), state)


# --- the config --------------------------------------------------------------------------


def test_the_new_fields_default_off_and_round_trip():
    for cfg in (DQNConfig(), DQNConfig.from_preset("paper"), DQNConfig.from_preset("improved")):
        assert (cfg.randomize, cfg.augment_shift) == (False, 0)
    on = DQNConfig.from_preset("improved", scenario="A,B,C,D", randomize=True, augment_shift=4)
    assert DQNConfig.from_json(on.to_json()) == on
    # a config written before the fields existed loads with them off
    improved = DQNConfig.from_preset("improved")
    old = {k: v for k, v in improved.to_dict().items() if k not in ("randomize", "augment_shift")}
    assert DQNConfig.from_json(json.dumps(old)) == improved


def test_a_shipped_model_without_the_fields_still_loads():
    from lapctl.policies.dqn.policy import DEFAULT_MODEL_PATH

    with safe_open(str(DEFAULT_MODEL_PATH), "pt") as fh:
        stored = json.loads(fh.metadata()["config"])
    assert "randomize" not in stored and "augment_shift" not in stored
    config = load_model(DEFAULT_MODEL_PATH).config
    assert config is not None and (config.randomize, config.augment_shift) == (False, 0)


@pytest.mark.parametrize(
    "overrides, needle",
    [
        ({"augment_shift": -1}, "augment_shift must be an integer in [0, 16]"),
        ({"augment_shift": 17}, "augment_shift must be an integer in [0, 16]"),
        ({"augment_shift": 5, "image_size": 32}, "augment_shift must be an integer in [0, 4]"),
        ({"augment_shift": True}, "augment_shift must be an integer"),
        ({"augment_shift": 2.0}, "augment_shift must be an integer"),
        ({"randomize": 1}, "randomize must be true or false"),
        ({"randomize": True}, "randomize is scenario D's appearance randomisation"),
        ({"randomize": True, "scenario": "mixed"}, "got scenario 'mixed'"),
        ({"scenario": "A,B,C"}, "is named 'mixed'"),
        ({"scenario": "D,A"}, "in the order A, B, C, D: 'A,D'"),
        ({"scenario": "A,A"}, "once"),
        ({"scenario": "A,E"}, "'E' is no scenario"),
        ({"scenario": "A, D"}, "' D' is no scenario"),
        ({"scenario": "E"}, "unknown scenario 'E'"),
        ({"scenario": ""}, "unknown scenario ''"),
    ],
)
def test_bad_values_are_refused(overrides, needle):
    with pytest.raises(ConfigurationError) as err:
        DQNConfig.from_preset("improved", **overrides)
    assert needle in str(err.value)


def test_randomize_goes_with_d_alone_or_in_a_mix():
    assert DQNConfig(scenario="D", randomize=True).randomize
    assert DQNConfig(scenario="C,D", randomize=True, augment_shift=16).augment_shift == 16


# --- the scenario mix --------------------------------------------------------------------


def test_mixed_draws_as_before_and_a_written_out_mix_draws_d():
    assert scenario_pool("mixed") == ("A", "B", "C")
    assert scenario_pool("A,B,C,D") == ("A", "B", "C", "D")
    assert scenario_pool("B,D") == ("B", "D") and scenario_pool("D") == ("D",)
    draws = [episode_seed(0, e)[1] for e in range(200)]
    assert [draw_scenario("mixed", d) for d in draws] == [("A", "B", "C")[d % 3] for d in draws]
    four = [draw_scenario("A,B,C,D", d) for d in draws]
    assert set(four) == {"A", "B", "C", "D"} and 30 < four.count("D") < 70


class TinyEnv(gymnasium.Env):
    """Two steps of a 32 px frame whose red channel names the scenario."""

    metadata = {"render_modes": []}

    def __init__(self, scenario: str) -> None:
        self.scenario = scenario
        self.observation_space = spaces.Box(0, 255, (32, 32, 3), np.uint8)
        self.action_space = spaces.Discrete(6)

    def _obs(self):
        return np.full((32, 32, 3), 40 * "ABCD".index(self.scenario), dtype=np.uint8)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._obs(), {"features": [0.5, 0.0, 0.15]}

    def step(self, action):
        self.t += 1
        return self._obs(), -0.1, False, self.t >= 2, {"features": [0.5, 0.0, 0.15]}


def _tiny(**kw):
    base = dict(image_size=32, batch_size=4, learning_starts=4, replay_capacity=200)
    return DQNConfig.from_preset("improved", **{**base, **kw})


def test_training_and_its_evaluation_draw_the_written_out_mix(tmp_path):
    cfg = _tiny(scenario="A,B,C,D", episodes=16, randomize=True, augment_shift=2)
    trainer = Trainer(cfg, tmp_path / "m", seed=0, env_factory=TinyEnv)
    evaluated = []
    evaluation = EvalCallback(
        every=16, episodes=8, env_factory=lambda s: evaluated.append(s) or TinyEnv(s)
    )
    trainer.train(callbacks=[evaluation])
    played = [r["scenario"] for r in read_log(tmp_path / "m" / "log.csv")]
    assert played == [draw_scenario(cfg.scenario, episode_seed(0, e)[1]) for e in range(16)]
    assert "D" in played and set(played) == {"A", "B", "C", "D"}
    assert len(evaluation.results) == 1 and evaluated == ["A", "B", "C", "D"]  # in turn
    card = json.loads((tmp_path / "m" / "model.json").read_text())
    assert "--scenario A,B,C,D" in card["command"] and "--randomize" in card["command"]
    assert "--augment-shift 2" in card["command"] and card["config"]["augment_shift"] == 2


def test_the_default_env_factory_randomises_only_d(tmp_path, monkeypatch):
    from lapctl.policies.dqn import trainer as trainer_module

    made = []
    monkeypatch.setattr(
        trainer_module, "make_env", lambda *a, **kw: made.append((a[1], kw)) or TinyEnv(a[1])
    )
    on = Trainer(_tiny(scenario="A,D", randomize=True), tmp_path / "on", seed=0)
    off = Trainer(_tiny(scenario="A,D"), tmp_path / "off", seed=0)
    for trainer in (on, off):
        trainer.env_factory("A")
        trainer.env_factory("D")
        trainer.close()
    assert [("randomize" in kw, kw.get("randomize")) for _, kw in made] == [
        (False, None),
        (True, True),
        (False, None),
        (False, None),
    ]


def test_a_tiny_randomised_augmented_run_writes_a_model(tiny_train, tmp_path):
    out = tmp_path / "run"
    assert tiny_train(out, "--scenario", "D", "--randomize", "--augment-shift", "2") == 0
    card = json.loads((out / "model.json").read_text())
    assert (card["config"]["randomize"], card["config"]["augment_shift"]) == (True, 2)
    assert card["scenario"] == "D" and card["updates"] > 0
    model = load_model(out / "model.safetensors")
    assert model.config is not None and model.config.randomize


# --- the command -------------------------------------------------------------------------


def _parsed_config(*argv):
    from lapctl.commands import train

    parser = argparse.ArgumentParser()
    train.add_parser(parser.add_subparsers())
    return train._config(parser.parse_args(["train", *argv]))


def test_the_flags_reach_the_config():
    cfg = _parsed_config("--scenario", "A,B,C,D", "--randomize", "--augment-shift", "4")
    assert (cfg.scenario, cfg.randomize, cfg.augment_shift) == ("A,B,C,D", True, 4)
    plain = _parsed_config()
    assert (plain.scenario, plain.randomize, plain.augment_shift) == ("A", False, 0)
    assert _parsed_config("--scenario", "mixed").scenario == "mixed"


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--randomize"], "randomize is scenario D's"),
        (["--scenario", "D", "--augment-shift", "40"], "augment_shift must be an integer in"),
        (["--scenario", "B,A"], "in the order A, B, C, D"),
        (["--resume", "--randomize"], "--randomize and --augment-shift cannot change on --resume"),
        (["--resume", "--augment-shift", "2"], "cannot change on --resume"),
    ],
)
def test_bad_flags_exit_2_and_write_nothing(argv, needle, tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["train", *argv, "--no-progress", "--out", str(out)]) == 2
    assert needle in capsys.readouterr().err
    assert not out.exists()
