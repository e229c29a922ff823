import numpy as np
import pytest
import torch

from lapctl.errors import CheckpointError, VisionError
from lapctl.policies import make_policy
from lapctl.policies.dqn.checkpoint import save_model, save_training_state
from lapctl.policies.dqn.config import DQNConfig
from lapctl.policies.dqn.network import QNetwork
from lapctl.policies.dqn.policy import DEFAULT_MODEL_PATH, DQNPolicy


@pytest.fixture
def model_path(tmp_path):
    torch.manual_seed(0)
    net = QNetwork(n_actions=6)
    return save_model(tmp_path / "m.safetensors", net, DQNConfig()), net


def frames(n=5):
    return np.random.default_rng(0).integers(0, 256, (n, 128, 128, 3), dtype=np.uint8)


def test_make_policy_loads_the_model_and_acts_greedily(model_path):
    path, net = model_path
    policy = make_policy("dqn", model_path=path)
    assert isinstance(policy, DQNPolicy)
    policy.reset(seed=0)
    with torch.no_grad():
        out = net.eval()(torch.from_numpy(frames()))
    for i, f in enumerate(frames()):
        action = policy.act(f, {})
        assert isinstance(action, int) and 0 <= action < 6
        assert action == int(out.q[i].argmax())
        d = policy.last_decision
        assert d is not None and d.action == action
        assert d.move == bool(out.move_logits[i].argmax() == 1)
        assert 0.0 <= d.move_probability <= 1.0
        assert policy.should_move(f) == d.move
    policy.reset()
    assert policy.last_decision is None


def test_policy_loads_a_training_checkpoint(tmp_path, model_path):
    _, net = model_path
    save_training_state(
        tmp_path / "c.pt", {"agent": {"online": net.state_dict()}, "config": DQNConfig().to_json()}
    )
    policy = DQNPolicy(tmp_path / "c.pt", num_threads=1)
    assert policy.act(frames(1)[0], {}) == DQNPolicy(model_path[0]).act(frames(1)[0], {})


def test_policy_refuses_bad_frames_and_files(tmp_path, model_path):
    policy = DQNPolicy(model_path[0])
    for bad in (np.zeros((64, 64, 3), np.uint8), np.zeros((128, 128, 3), np.float32)):
        with pytest.raises(VisionError):
            policy.act(bad, {})
    (tmp_path / "junk.safetensors").write_bytes(b"not a model")
    with pytest.raises(CheckpointError):
        make_policy("dqn", model_path=tmp_path / "junk.safetensors")


def test_default_model_path():
    assert DEFAULT_MODEL_PATH.name == "dqn_recover.safetensors"
    assert DEFAULT_MODEL_PATH.parent.name == "models"
    if not DEFAULT_MODEL_PATH.exists():  # not shipped yet: a clear error, not a crash
        with pytest.raises(CheckpointError, match="does not exist"):
            DQNPolicy()
    else:
        assert DQNPolicy().n_actions in (6, 7)
