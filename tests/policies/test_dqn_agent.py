import warnings

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from lapctl.errors import CheckpointError, ConfigurationError
from lapctl.policies.dqn import agent as agent_mod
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


def count_trunk_passes(agent: DQNAgent, seen: list[int]) -> None:
    """Record the batch size of every trunk pass of ``agent.online`` into ``seen``.

    The trunk runs once per ``features`` call; forward hooks would miss the no-grad
    path, which calls the blocks as functions. ``del agent.online.features`` undoes it.
    """
    features = agent.online.features

    def counting(frames):
        seen.append(frames.shape[0])
        return features(frames)

    agent.online.features = counting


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
        {"scenario": "E"},
        {"image_size": 100},
        {"batch_size": 64, "replay_capacity": 10},
        {"no_such_field": 1},
        {"learning_rate": float("inf")},
        {"move_loss_weight": float("inf")},
        {"priority_epsilon": float("inf")},
        {"double_dqn": "no"},  # a truthy string is not a yes
        {"tensorboard": 1},
        {"checkpoint_replay": None},
        {"replay_capacity": 10**12},
        {"image_size": 2**25},
    ):
        with pytest.raises(ConfigurationError):
            DQNConfig.from_preset("paper", **bad)
    with pytest.raises(ConfigurationError):
        DQNConfig.from_preset("fast")
    with pytest.raises(ConfigurationError):
        resolve_device("tpu")


def test_move_head_loss_includes_the_final_frames_only_seen_as_next_observations():
    """Recovery: every first observation says "move"; only final frames say "no move"."""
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


@pytest.mark.parametrize("preset", ["paper", "improved"])
def test_one_online_pass_over_the_next_frames_and_the_move_loss_over_all_frames(preset):
    torch.manual_seed(0)
    cfg = small_config(preset, batch_size=16)
    agent = DQNAgent(cfg, "cpu")
    batch = filled_buffer().sample(16, np.random.default_rng(3), cfg.n_step, cfg.gamma)
    seen: list[int] = []
    count_trunk_passes(agent, seen)
    agent.update(batch)
    del agent.online.features
    assert seen == [16, 16]  # the batch with gradient, the next frames once (no gradient)
    _, _, move, _, _ = agent._losses(batch)
    with torch.no_grad():
        first = agent.online(torch.from_numpy(batch.observations)).move_logits
        nxt = agent.online(torch.from_numpy(batch.next_observations)).move_logits
    expected = torch.nn.functional.cross_entropy(
        torch.cat([first, nxt]),
        torch.from_numpy(np.concatenate([batch.move_labels, batch.next_move_labels])),
    )
    assert torch.isclose(move.detach(), expected, atol=1e-5)


def test_td_loss_is_the_mean_of_the_per_transition_losses():
    config = small_config("improved")
    torch.manual_seed(0)
    agent = DQNAgent(config)
    batch = filled_buffer().sample(16, np.random.default_rng(2), config.n_step, config.gamma)
    y = agent.td_targets(batch)
    with torch.no_grad():
        q = agent.online(torch.from_numpy(batch.observations)).q
    q_taken = q.gather(1, torch.from_numpy(batch.actions)[:, None])[:, 0]
    per = torch.nn.functional.smooth_l1_loss(q_taken, y, reduction="none")
    assert float(agent.td_loss(batch)) == pytest.approx(float(per.mean()), rel=1e-5)


@pytest.mark.filterwarnings("ignore:precision=.bf16. on a:RuntimeWarning")
def test_bf16_update_is_close_to_fp32_and_reduces_td_loss():
    fp32 = small_config("improved")
    bf16 = small_config("improved", precision="bf16")
    batch = filled_buffer().sample(64, np.random.default_rng(1), fp32.n_step, fp32.gamma)
    torch.manual_seed(0)
    a = DQNAgent(fp32)
    torch.manual_seed(0)
    b = DQNAgent(bf16)
    # same weights; bfloat16 passes agree to about three significant digits
    ya, yb = a.td_targets(batch), b.td_targets(batch)
    assert yb.dtype == torch.float32
    np.testing.assert_allclose(yb.numpy(), ya.numpy(), atol=0.05)
    before = float(b.td_loss(batch))
    assert before == pytest.approx(float(a.td_loss(batch)), rel=0.05)
    stats = b.update(batch)
    assert np.isfinite(stats.loss)
    assert all(p.dtype == torch.float32 for p in b.online.parameters())  # master weights
    assert float(b.td_loss(batch)) < before
    with pytest.raises(ConfigurationError, match="precision"):
        small_config("improved", precision="fp16")


def test_feature_head_learns_the_stored_features_and_round_trips():
    cfg = small_config("improved", feature_loss_weight=1.0)
    rng = np.random.default_rng(4)
    buf = ReplayBuffer(capacity=200, frame_shape=(32, 32, 3))

    def frame_and_features(v):  # a plain frame whose brightness is its "x"
        return np.full((32, 32, 3), v, dtype=np.uint8), [v / 128.0 - 1.0, 0.0, 0.0]

    for _ in range(4):
        f, feats = frame_and_features(int(rng.integers(256)))
        buf.start_episode(f, 1, feats)
        for t in range(8):
            f, feats = frame_and_features(int(rng.integers(256)))
            buf.add(0, -0.1, f, t == 7, False, 1, None if t == 3 else feats)  # some without
    torch.manual_seed(0)
    agent = DQNAgent(cfg)
    assert agent.feature_head is not None
    batch = buf.sample(32, np.random.default_rng(0), cfg.n_step, cfg.gamma)
    first = agent.update(batch).feature_loss
    for _ in range(30):
        last = agent.update(batch).feature_loss
    assert np.isfinite(first) and last < 0.5 * first
    twin = DQNAgent(cfg)
    twin.load_state_dict(agent.state_dict())
    torch.testing.assert_close(twin.feature_head.weight, agent.feature_head.weight)
    # the head is an extra of training: the network itself is Table 1's
    assert "feature_head" not in dict(agent.online.named_modules())
    without = DQNAgent(small_config("improved", feature_loss_weight=0.0))
    assert without.feature_head is None and np.isnan(without.update(batch).feature_loss)
    state = agent.state_dict()
    del state["feature_head"]
    with pytest.raises(CheckpointError):
        twin.load_state_dict(state)


def test_without_the_move_loss_the_next_frames_get_no_online_pass():
    torch.manual_seed(0)
    cfg = small_config("paper", batch_size=16, move_loss_weight=0.0)
    agent = DQNAgent(cfg, "cpu")
    batch = filled_buffer().sample(16, np.random.default_rng(3), cfg.n_step, cfg.gamma)
    seen: list[int] = []
    count_trunk_passes(agent, seen)
    before = [p.detach().clone() for p in agent.online.move_head.parameters()]
    stats = agent.update(batch)
    del agent.online.features
    assert seen == [16]  # the batch with gradient only (the target net has its own pass)
    assert all(
        torch.equal(a, b) for a, b in zip(before, agent.online.move_head.parameters(), strict=True)
    )
    assert np.isfinite(stats.move_loss) and np.isfinite(stats.td_loss)


def test_bf16_on_a_cpu_that_emulates_it_is_warned_about(monkeypatch):
    # hardware bfloat16 is AVX-512 BF16 or AMX; AVX-512 alone (Skylake) still emulates it
    native = agent_mod.bf16_is_native("cpu")
    assert native == (torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported())
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: False)
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: True)
    assert agent_mod.bf16_is_native("cpu") is True
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: False)
    assert agent_mod.bf16_is_native("cpu") is False
    # a torch without one of those tests asks oneDNN too, whose broader test says yes on
    # AVX-512 without BF16: the instruction-set test it has still decides
    monkeypatch.delattr(torch.cpu, "_is_amx_tile_supported")
    monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: True, raising=False)
    assert agent_mod.bf16_is_native("cpu") is False
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: True)
    assert agent_mod.bf16_is_native("cpu") is True
    monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: False)
    assert agent_mod.bf16_is_native("cpu") is False
    # without either test, oneDNN's answer is all there is
    monkeypatch.delattr(torch.cpu, "_is_avx512_bf16_supported")
    assert agent_mod.bf16_is_native("cpu") is False
    monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: True)
    assert agent_mod.bf16_is_native("cpu") is True
    monkeypatch.setattr(agent_mod, "bf16_is_native", lambda device="cpu": False)
    with pytest.warns(RuntimeWarning, match="without native bfloat16.*training") as w:
        DQNAgent(small_config("improved", precision="bf16"))
    assert w[0].filename == __file__
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        DQNAgent(small_config("improved"))  # float32: nothing to warn about
    monkeypatch.setattr(agent_mod, "bf16_is_native", lambda device="cpu": True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        DQNAgent(small_config("improved", precision="bf16"))


def test_config_stores_numpy_numbers_as_the_python_ones_json_takes():
    cfg = DQNConfig.from_preset(
        "paper", episodes=np.int64(5), image_size=np.int32(64), gamma=np.float32(0.5),
        scope_angle_deg=np.int64(0), instruments=np.int64(1), max_grad_norm=np.float64(2.0),
    )  # fmt: skip
    fields = cfg.to_dict()
    assert [
        type(fields[k]) for k in ("episodes", "image_size", "scope_angle_deg", "instruments")
    ] == [int] * 4
    assert type(fields["gamma"]) is float and type(fields["max_grad_norm"]) is float
    assert DQNConfig.from_json(cfg.to_json()) == cfg
    for bad in ({"episodes": 5.0}, {"episodes": True}, {"gamma": True}, {"gamma": "0.5"}):
        with pytest.raises(ConfigurationError):
            DQNConfig.from_preset("paper", **bad)
