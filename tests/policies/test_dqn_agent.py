import numpy as np
import pytest
import torch

from lapctl.errors import ConfigurationError
from lapctl.policies.dqn.agent import DQNAgent, resolve_device
from lapctl.policies.dqn.config import DQNConfig
from lapctl.policies.dqn.replay import ReplayBuffer


def small_config(preset: str, **kw) -> DQNConfig:
    return DQNConfig.from_preset(preset, image_size=32, replay_capacity=200, **kw)


def filled_buffer(seed: int = 0) -> ReplayBuffer:
    rng = np.random.default_rng(seed)
    buf = ReplayBuffer(capacity=200, frame_shape=(32, 32, 3))
    for _ in range(6):
        buf.start_episode(rng.integers(0, 256, (32, 32, 3), dtype=np.uint8), int(rng.integers(2)))
        for t in range(10):
            buf.add(
                int(rng.integers(6)),
                float(rng.uniform(-1, 0)) if t < 9 else 3.0,
                rng.integers(0, 256, (32, 32, 3), dtype=np.uint8),
                terminated=t == 9,
                truncated=False,
                next_move_label=int(rng.integers(2)),
            )
    return buf


@pytest.mark.parametrize(
    "config",
    [
        small_config("improved"),
        small_config("paper", learning_rate=1e-4),  # paper's loss/optimiser, small step
    ],
    ids=["improved", "paper-rmsprop-mse"],
)
def test_one_update_reduces_td_loss_on_a_fixed_batch(config):
    torch.manual_seed(0)
    agent = DQNAgent(config)
    batch = filled_buffer().sample(64, np.random.default_rng(1), config.n_step, config.gamma)
    before = float(agent.td_loss(batch))
    stats = agent.update(batch)
    after = float(agent.td_loss(batch))
    assert stats.td_loss == pytest.approx(before, rel=1e-5)
    assert after < before
    assert agent.updates == 1


def test_target_synced_after_configured_updates():
    config = small_config("improved", target_update_every=3)
    torch.manual_seed(0)
    agent = DQNAgent(config)
    buf = filled_buffer()
    rng = np.random.default_rng(0)

    def same() -> bool:
        return all(
            torch.equal(a, b)
            for a, b in zip(
                agent.online.state_dict().values(), agent.target.state_dict().values(), strict=True
            )
        )

    assert same()
    synced = []
    for _ in range(6):
        synced.append(agent.update(buf.sample(16, rng)).target_synced)
        if agent.updates % 3:
            assert not same()
        else:
            assert same()
    assert synced == [False, False, True, False, False, True]


@pytest.mark.parametrize("double", [False, True])
def test_td_targets_double_and_vanilla(double):
    config = small_config("improved", double_dqn=double, target_update_every=1000)
    torch.manual_seed(0)
    agent = DQNAgent(config)
    buf = filled_buffer()
    rng = np.random.default_rng(0)
    agent.update(buf.sample(16, rng))  # online and target now differ
    batch = buf.sample(32, rng, n_step=3, gamma=0.9)
    nxt = torch.from_numpy(batch.next_observations)
    with torch.no_grad():
        qt = agent.target.q_values(nxt)
        chooser = agent.online.q_values(nxt) if double else qt
        best = chooser.argmax(1)
        expected = (
            torch.from_numpy(batch.returns)
            + torch.from_numpy(batch.discounts) * qt.gather(1, best[:, None])[:, 0]
        )
    torch.testing.assert_close(agent.td_targets(batch), expected)
    assert (batch.discounts[batch.discounts > 0] <= 0.9).all()


def test_epsilon_greedy():
    torch.manual_seed(0)
    agent = DQNAgent(small_config("paper"))
    frame = np.random.default_rng(0).integers(0, 256, (32, 32, 3), dtype=np.uint8)
    greedy = int(np.argmax(agent.q_values(frame)))
    rng = np.random.default_rng(0)
    assert {agent.act(frame, 0.0, rng) for _ in range(20)} == {greedy}
    counts = np.bincount([agent.act(frame, 1.0, rng) for _ in range(600)], minlength=6)
    assert (counts > 60).all()


def test_config_presets_and_validation():
    paper = DQNConfig.from_preset("paper")
    assert (paper.optimizer, paper.learning_rate, paper.gamma) == ("rmsprop", 0.002, 0.9)
    assert (paper.epsilon(0), paper.epsilon(10**6)) == (0.1, 0.1)
    assert (paper.batch_size, paper.replay_capacity, paper.learning_starts) == (64, 20000, 200)
    assert (paper.train_every, paper.target_update_every, paper.episodes) == (5, 200, 8000)
    assert (paper.double_dqn, paper.n_step, paper.loss) == (False, 1, "mse")
    imp = DQNConfig.from_preset("improved")
    assert imp.double_dqn and imp.n_step > 1 and imp.loss == "huber" and imp.optimizer == "adam"
    assert imp.epsilon(0) == 1.0 and imp.epsilon(imp.epsilon_decay_steps) == imp.epsilon_end
    assert DQNConfig.from_json(imp.to_json()) == imp
    for bad in (
        {"gamma": 1.5},
        {"episodes": 0},
        {"scenario": "D"},
        {"image_size": 100},
        {"batch_size": 64, "replay_capacity": 10},
        {"no_such_field": 1},
    ):
        with pytest.raises(ConfigurationError):
            DQNConfig.from_preset("paper", **bad)
    with pytest.raises(ConfigurationError):
        DQNConfig.from_preset("fast")
    with pytest.raises(ConfigurationError):
        resolve_device("tpu")


def test_move_head_loss_includes_the_final_frames_only_seen_as_next_observations():
    """Recovery: every first observation says "move"; only final frames say "no move"."""
    import numpy as np
    import torch
    import torch.nn.functional as F

    from lapctl.policies.dqn.agent import DQNAgent
    from lapctl.policies.dqn.config import DQNConfig
    from lapctl.policies.dqn.replay import ReplayBuffer

    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    size = 32
    cfg = DQNConfig.from_preset("improved", image_size=size, batch_size=16)
    agent = DQNAgent(cfg, "cpu")
    buf = ReplayBuffer(200, (size, size, 3))
    dark = np.zeros((size, size, 3), np.uint8)
    bright = np.full((size, size, 3), 200, np.uint8)  # the "in tolerance" look
    for _ in range(20):
        buf.start_episode(dark, 1)
        for k in range(3):
            last = k == 2
            buf.add(
                0, 3.0 if last else -0.5, bright if last else dark, last, False, 0 if last else 1
            )
    batch = buf.sample(16, rng, cfg.n_step, cfg.gamma)
    assert set(batch.move_labels.tolist()) == {1}  # first frames never say "no move"
    assert set(batch.next_move_labels.tolist()) == {0}  # n-step: the final frame
    _, _, move, _, _ = agent._losses(batch)
    with torch.no_grad():
        first = agent.online(torch.from_numpy(batch.observations)).move_logits
        nxt = agent.online(torch.from_numpy(batch.next_observations)).move_logits
    expected = F.cross_entropy(
        torch.cat([first, nxt]),
        torch.from_numpy(np.concatenate([batch.move_labels, batch.next_move_labels])),
    )
    assert torch.isclose(move.detach(), expected, atol=1e-5)
