"""Expert labels on the agent's own states (``expert_label_weight``, DAgger-style labelling)."""

import numpy as np
import pytest
import torch

from lapctl.errors import CheckpointError, ConfigurationError
from lapctl.evaluation.episode import policy_seed
from lapctl.policies.dqn.agent import DQNAgent, large_margin_loss
from lapctl.policies.dqn.checkpoint import load_arrays, load_model
from lapctl.policies.dqn.config import DQNConfig
from lapctl.policies.dqn.replay import ReplayBuffer
from lapctl.policies.dqn.trainer import (
    DEMO_LOG_COLUMNS,
    EXPERT_LOG_COLUMNS,
    LOG_COLUMNS,
    Trainer,
    episode_seed,
    read_log,
)

from .test_dqn_demos import BlobDemonstrator
from .test_dqn_trainer import DETERMINISTIC, blob_factory, ck, tiny


def labelled(**kw):
    base = dict(expert_label_weight=1.0, num_threads=1, episodes=3)
    base.update(kw)
    return tiny(**base)


def run(path, cfg, demonstrator=None, seed=3, callbacks=None):
    demo = demonstrator if demonstrator is not None else BlobDemonstrator()
    trainer = Trainer(
        cfg, path, seed=seed, env_factory=blob_factory, demonstrator=lambda scenario, env: demo
    )
    trainer.train(callbacks=callbacks)
    return trainer, demo


class NeverCalled:
    def __init__(self, *args):
        raise AssertionError("the demonstrator was built without expert labels or demos")


def test_each_frame_of_the_agents_episodes_carries_the_demonstrators_action(tmp_path):
    trainer, demo = run(tmp_path / "r", labelled(), seed=3)
    # reset once per training episode with the policy's own seed of that episode's env seed
    assert [s for s, _, _ in demo.episodes] == [
        policy_seed(episode_seed(3, e)[0]) for e in range(3)
    ]
    buf = trainer.buffer
    # every frame asked, in order, but each episode's last, which starts no transition
    asked, labels = [], []
    for _, fs, acts in demo.episodes:
        asked += [len(labels) + i for i in range(len(fs))]
        labels += [*acts, -1]
    assert len(labels) == buf.frames_written < buf.capacity
    frames = [f for _, fs, _ in demo.episodes for f in fs]
    np.testing.assert_array_equal(buf.frames[asked], np.stack(frames))
    np.testing.assert_array_equal(buf.expert_actions[: len(labels)], labels)
    assert (buf.expert_actions[len(labels) :] == -1).all()
    has = np.array(labels) >= 0
    # the agent acted on its own (epsilon-greedy), not as labelled
    assert (buf.actions[: len(labels)][has] != np.array(labels)[has]).any()
    log = read_log(tmp_path / "r" / "log.csv")
    assert tuple(log[0]) == LOG_COLUMNS + EXPERT_LOG_COLUMNS
    updated = [r for r in log if r["loss"] != "nan"]
    assert updated and all(0 <= float(r["expert_agreement"]) <= 1 for r in updated)
    assert all(float(r["expert_loss"]) >= 0 for r in updated)


def test_labelling_alone_changes_nothing_the_agent_sees_or_does(tmp_path):
    # no update before the run ends: the labels' loss never applies, so the episodes
    # must be those of a run without labels (the demonstrator only reads)
    kw = dict(episodes=3, learning_starts=10_000)
    plain = Trainer(tiny(**kw), tmp_path / "p", seed=5, env_factory=blob_factory)
    plain.train()
    with_labels, _ = run(tmp_path / "l", labelled(**kw), seed=5)
    a, b = plain.buffer, with_labels.buffer
    assert a.frames_written == b.frames_written > 0
    for name in ("frames", "actions", "rewards", "flags", "labels"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert (a.expert_actions == -1).all()
    assert (b.expert_actions[: b.frames_written] == -1).sum() == 3  # the 3 episodes' last frames


def test_off_the_demonstrator_is_never_asked_and_the_run_saves_as_before(tmp_path):
    trainer = Trainer(
        tiny(episodes=2), tmp_path / "r", seed=3, env_factory=blob_factory, demonstrator=NeverCalled
    )
    trainer.train(callbacks=ck())
    assert tuple(read_log(tmp_path / "r" / "log.csv")[0]) == LOG_COLUMNS
    assert (trainer.buffer.expert_actions == -1).all()
    (replay,) = (tmp_path / "r").glob("replay-*.npz")
    assert set(load_arrays(replay)) == set(ReplayBuffer._ARRAYS) - {"expert_actions"} | {
        "meta",
        "frame_shape",
    }
    batch = trainer.buffer.sample(8, np.random.default_rng(0))
    stats = trainer.agent.update(batch)
    assert np.isnan(stats.expert_loss) and np.isnan(stats.expert_agreement)


def test_the_update_adds_the_weighted_margin_loss_on_labelled_agent_rows_only(tmp_path):
    cfg = labelled(
        demo_episodes=4, pretrain_updates=2, expert_label_weight=0.5, learning_starts=10_000
    )
    trainer, _ = run(tmp_path / "r", cfg)
    rng = np.random.default_rng(1)
    demo = trainer.demos.buffer.sample(3, rng, cfg.n_step, cfg.gamma)
    own = trainer.buffer.sample(5, rng, cfg.n_step, cfg.gamma)
    assert (demo.expert_actions == -1).all() and (own.expert_actions >= 0).all()
    experts = own.expert_actions.copy()
    experts[[1, 3]] = -1  # two agent rows without a label
    own = type(own)(**{**own.__dict__, "expert_actions": experts})
    batch = type(own).join(demo, own)
    agent = trainer.agent
    off = DQNAgent(cfg.with_overrides(expert_label_weight=0.0))
    off.online.load_state_dict(agent.online.state_dict())
    off.target.load_state_dict(agent.target.state_dict())
    off.feature_head.load_state_dict(agent.feature_head.state_dict())
    with torch.no_grad():
        base = off._losses(batch, n_demo=3)[0]
        total = agent._losses(batch, n_demo=3)[0]
        q = agent.online(torch.from_numpy(batch.observations)).q.float()
    rows = [3, 5, 7]  # agent rows 0, 2 and 4
    expected, agree = large_margin_loss(q[rows], torch.from_numpy(experts[[0, 2, 4]]), 0.8)
    assert float(expected) > 0
    # (the totals are sums of float32 losses: their difference is good to about 1e-4)
    assert float(total - base) == pytest.approx(0.5 * float(expected), abs=1e-4)
    assert agent._last_expert == pytest.approx((float(expected), float(agree)), rel=1e-5)
    none = type(own)(**{**batch.__dict__, "expert_actions": np.full(8, -1)})
    with torch.no_grad():
        assert float(agent._losses(none, n_demo=3)[0]) == pytest.approx(float(base), rel=1e-6)
    assert np.isnan(agent._last_expert[0])


def test_the_margin_loss_on_labels_moves_greedy_actions_to_them(tmp_path):
    cfg = labelled(
        episodes=4,
        learning_starts=10_000,  # the run only collects labelled frames
        batch_size=16,
        learning_rate=3e-3,
        move_loss_weight=0.0,
        feature_loss_weight=0.0,
    )
    trainer, _ = run(tmp_path / "r", cfg)
    buf, agent = trainer.buffer, trainer.agent
    has = (buf.flags & 1) != 0

    def agreement():
        with torch.no_grad():
            q = agent.online(torch.from_numpy(buf.frames[has])).q
        return float((q.argmax(1).numpy() == buf.expert_actions[has]).mean())

    before = agreement()
    rng = np.random.default_rng(0)
    for _ in range(150):
        stats = agent.update(buf.sample(16, rng, cfg.n_step, cfg.gamma))
    after = agreement()
    assert before < 0.5 and after >= 0.9, (before, after)
    assert stats.expert_agreement >= 0.8


def test_replay_round_trip_keeps_the_labels_and_an_old_state_loads_without(tmp_path):
    buf = ReplayBuffer(6, (2, 2, 3))
    frame = np.zeros((2, 2, 3), np.uint8)
    buf.start_episode(frame, expert_action=2)
    buf.add(1, 0.5, frame + 1, False, False, next_expert_action=4)
    buf.add(0, 1.0, frame + 2, True, False)  # the final frame: no label given
    state = buf.state_dict()
    np.testing.assert_array_equal(state["expert_actions"], [2, 4, -1])
    back = ReplayBuffer(6, (2, 2, 3))
    back.load_state_dict(state)
    np.testing.assert_array_equal(back.expert_actions, [2, 4, -1, -1, -1, -1])
    batch = back.sample(20, np.random.default_rng(0))
    np.testing.assert_array_equal(batch.expert_actions, np.where(batch.actions == 1, 2, 4))
    # a state saved before the labels existed has no such array: it loads as none
    old = {k: v for k, v in state.items() if k != "expert_actions"}
    back.load_state_dict(old)
    assert (back.expert_actions == -1).all() and len(back) == 2
    # a buffer without labels saves exactly the arrays it saved before they existed
    plain = ReplayBuffer(6, (2, 2, 3))
    plain.start_episode(frame)
    assert "expert_actions" not in plain.state_dict()
    with pytest.raises(CheckpointError, match="'expert_actions' has shape"):
        back.load_state_dict({**state, "expert_actions": np.array([1, 2], np.int8)})


@pytest.mark.parametrize("bad", [-2, 1.0, True, 128])
def test_the_replay_refuses_a_bad_expert_action(bad):
    buf = ReplayBuffer(4, (2, 2, 3))
    frame = np.zeros((2, 2, 3), np.uint8)
    with pytest.raises(ConfigurationError, match="expert_action must be an integer in"):
        buf.start_episode(frame, expert_action=bad)
    buf.start_episode(frame)
    with pytest.raises(ConfigurationError, match="expert_action must be an integer in"):
        buf.add(0, 0.0, frame, False, False, next_expert_action=bad)
    assert buf.frames_written == 1


def test_a_demonstrator_label_outside_the_actions_is_refused(tmp_path):
    class Bad(BlobDemonstrator):
        def act(self, obs, info):
            return 6

    with pytest.raises(ConfigurationError, match="labelled a state with 6, not one of the run's 6"):
        run(tmp_path / "r", labelled(), Bad())


def test_resume_with_labels_continues_exactly(tmp_path):
    cfg = labelled(episodes=6, demo_episodes=4, pretrain_updates=2)
    run(tmp_path / "full", cfg, callbacks=ck())
    run(tmp_path / "part", cfg.with_overrides(episodes=4), callbacks=ck())
    assert "expert_actions" in load_arrays(next((tmp_path / "part").glob("replay-*.npz")))
    resumed = Trainer.resume(
        tmp_path / "part",
        episodes=6,
        env_factory=blob_factory,
        demonstrator=lambda scenario, env: BlobDemonstrator(),
    )
    resumed.train(callbacks=ck())
    a, b = read_log(tmp_path / "full" / "log.csv"), read_log(tmp_path / "part" / "log.csv")
    assert tuple(b[0]) == LOG_COLUMNS + DEMO_LOG_COLUMNS + EXPERT_LOG_COLUMNS
    keys = (*DETERMINISTIC, *DEMO_LOG_COLUMNS, *EXPERT_LOG_COLUMNS)
    assert [{k: r[k] for k in keys} for r in a] == [{k: r[k] for k in keys} for r in b]
    wa = load_model(tmp_path / "full" / "model.safetensors").network.state_dict()
    wb = load_model(tmp_path / "part" / "model.safetensors").network.state_dict()
    assert all(np.array_equal(wa[k].numpy(), wb[k].numpy()) for k in wa)
    assert "--expert-label-weight 1.0" in (tmp_path / "part" / "model.json").read_text()


@pytest.mark.parametrize(
    ("value", "message"),
    [
        (-0.5, "expert_label_weight must be a finite number >= 0"),
        (float("nan"), "expert_label_weight must be a finite number"),
        (float("inf"), "expert_label_weight must be a finite number"),
        ("1", "expert_label_weight must be a number"),
        (True, "expert_label_weight must be a"),
    ],
)
def test_config_refuses_a_bad_weight(value, message):
    with pytest.raises(ConfigurationError, match=message):
        DQNConfig.from_preset("improved", expert_label_weight=value)


def test_config_defaults_off_round_trips_and_takes_a_margin_without_demos():
    assert DQNConfig().expert_label_weight == 0.0
    cfg = DQNConfig(expert_label_weight=2.0, demo_margin=0.5)  # no demonstrations needed
    assert DQNConfig.from_json(cfg.to_json()) == cfg
    with pytest.raises(ConfigurationError, match="demo_margin=0.5 set without demonstrations"):
        DQNConfig(demo_margin=0.5)
    # a config saved before the field existed loads with it off
    old = {k: v for k, v in DQNConfig().to_dict().items() if k != "expert_label_weight"}
    assert DQNConfig.from_dict(old).expert_label_weight == 0.0


def test_cli_flag_sets_the_field_and_bad_values_exit_2(tmp_path, capsys):
    from lapctl.cli import _build_parser, main
    from lapctl.commands.train import _config

    args = _build_parser().parse_args("train --expert-label-weight 0.7".split())
    assert _config(args).expert_label_weight == 0.7
    for bad in ("-1", "nan"):
        assert main(["train", "--expert-label-weight", bad, "--out", str(tmp_path / "x")]) == 2
        assert "expert_label_weight must be a finite number" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
    assert main(["train", "--resume", "--expert-label-weight", "1", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "--expert-label-weight" in err and "cannot change on --resume" in err


def test_real_env_labels_by_the_default_demonstrator_leave_the_episodes_as_they_were(tmp_path):
    cfg = DQNConfig.from_preset(
        "improved", episodes=2, max_steps=6, learning_starts=10_000, replay_capacity=50
    )
    plain = Trainer(cfg.with_overrides(num_threads=1), tmp_path / "p", seed=0)
    plain.train()
    labelled = Trainer(cfg.with_overrides(num_threads=1, expert_label_weight=1.0), tmp_path / "l")
    labelled.train()
    a, b = plain.buffer, labelled.buffer
    n = b.frames_written
    assert n == a.frames_written > 0
    for name in ("frames", "actions", "rewards", "flags", "labels", "features"):
        np.testing.assert_array_equal(getattr(a, name)[:n], getattr(b, name)[:n])
    labels = b.expert_actions[:n]
    assert (labels == -1).sum() == 2  # the two episodes' last frames start no transition
    assert ((labels[labels >= 0]) < 6).all()
