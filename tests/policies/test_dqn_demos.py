"""Learning from demonstrations (DQfD): the margin loss, the demo buffer, mixing, pretraining, resume."""

import numpy as np
import pytest
import torch

from lapctl.errors import CheckpointError, ConfigurationError
from lapctl.evaluation.episode import policy_seed
from lapctl.policies.dqn.agent import DQNAgent, large_margin_loss
from lapctl.policies.dqn.callbacks import Callback
from lapctl.policies.dqn.checkpoint import load_model
from lapctl.policies.dqn.config import DQNConfig
from lapctl.policies.dqn.demos import demo_seed, make_demonstrator
from lapctl.policies.dqn.trainer import (
    DEMO_LOG_COLUMNS,
    LOG_COLUMNS,
    Trainer,
    episode_seed,
    read_log,
)
from lapctl.policies.ibvs.feature_source import OracleFeatureSource, PairOracleFeatureSource
from lapctl.policies.ibvs.pair_policy import PairDiscreteIBVSPolicy
from lapctl.policies.ibvs.policy import DiscreteIBVSPolicy

from .test_dqn_trainer import DETERMINISTIC, blob_factory, ck, tiny


class BlobDemonstrator:
    """Steers BlobEnv's square to the centre at size 3 from its ground truth (x, then y, then size).

    ``fail_every``: every such reset seed (its residue 0) it plays action 0 only and fails.
    """

    def __init__(self, fail_every=0):
        self.fail_every = fail_every
        self.episodes = []  # (seed, [frames], [actions])
        self.failing = False

    def reset(self, seed=None):
        self.failing = bool(self.fail_every) and seed % self.fail_every == 0
        self.episodes.append((seed, [], []))

    def act(self, obs, info):
        x, y, s = info["features"]
        if self.failing:
            a = 0
        elif abs(x) > 1:
            a = 1 if x < 0 else 0
        elif abs(y) > 1:
            a = 3 if y < 0 else 2
        else:
            a = 5 if s < 3 else 4
        self.episodes[-1][1].append(obs.copy())
        self.episodes[-1][2].append(a)
        return a


def demo_cfg(**kw):
    base = dict(demo_episodes=6, pretrain_updates=10, demo_fraction=0.25, num_threads=1)
    base.update(kw)
    return tiny(**base)


def blob_trainer(path, cfg, demonstrator=None, seed=3):
    demo = demonstrator or BlobDemonstrator()
    return Trainer(
        cfg, path, seed=seed, env_factory=blob_factory, demonstrator=lambda scenario, env: demo
    )


def test_large_margin_loss_by_hand():
    q = torch.tensor([[1.0, 0.5, 0.9], [0.0, 2.0, -1.0], [3.0, 1.0, 0.0]], requires_grad=True)
    expert = torch.tensor([0, 0, 0])
    loss, agreement = large_margin_loss(q, expert, 0.8)
    assert loss.requires_grad and not agreement.requires_grad
    # row 0: max(1.0, 1.3, 1.7) - 1.0 = 0.7; row 1: max(0.0, 2.8, -0.2) - 0 = 2.8;
    # row 2: a_E beats the others by more than the margin: max(3.0, 1.8, 0.8) - 3.0 = 0
    assert loss.item() == pytest.approx((0.7 + 2.8 + 0.0) / 3)
    assert float(agreement) == pytest.approx(2 / 3)  # rows 0 and 2 are greedy on a_E
    loss.backward()  # the gradient raises Q(s, a_E) and lowers the violating maximum
    np.testing.assert_allclose(
        q.grad.numpy(), np.array([[-1, 0, 1], [-1, 1, 0], [0, 0, 0]]) / 3, atol=1e-7
    )
    assert large_margin_loss(q, expert, 0.0)[0].item() == pytest.approx((0.0 + 2.0 + 0.0) / 3)


def test_update_adds_the_weighted_margin_loss_on_the_demo_rows_only(tmp_path):
    cfg = demo_cfg()
    trainer = blob_trainer(tmp_path / "r", cfg)
    trainer.train(callbacks=ck())
    batch = trainer.demos.buffer.sample(8, np.random.default_rng(0), cfg.n_step, cfg.gamma)
    agent = trainer.agent
    with torch.no_grad():
        base = agent._losses(batch)[0]
        with_demo = agent._losses(batch, n_demo=3)[0]
        q = agent.online(torch.from_numpy(batch.observations)).q.float()
    expected, _ = large_margin_loss(q[:3], torch.from_numpy(batch.actions[:3]), cfg.demo_margin)
    assert float(with_demo - base) == pytest.approx(
        cfg.demo_loss_weight * float(expected), rel=1e-5
    )
    assert float(expected) > 0
    with pytest.raises(ConfigurationError, match="n_demo must be an integer in"):
        agent.update(batch, n_demo=9)


def test_demo_buffer_holds_only_successful_demos_and_interaction_never_overwrites_it(tmp_path):
    demo = BlobDemonstrator(fail_every=3)
    cfg = demo_cfg(demo_episodes=9, episodes=8)
    trainer = blob_trainer(tmp_path / "r", cfg, demo)

    class Snapshot(Callback):
        def on_episode_end(self, trainer, row):
            if row["episode"] == 1:
                self.arrays = {k: v.copy() for k, v in trainer.demos.buffer.state_dict().items()}
            return True

    snap = Snapshot()
    trainer.train(callbacks=[snap, *ck()])
    # the demonstrations' seeds: their own stream, none a training episode's; the
    # demonstrator is reset with the policy's own seed of each, as run_episode does
    seeds = [demo_seed(3, k)[0] for k in range(9)]
    assert [s for s, _, _ in demo.episodes] == [policy_seed(s) for s in seeds]
    assert not set(seeds) & {episode_seed(3, e)[0] for e in range(cfg.episodes)}
    good = [(f, a) for s, f, a in demo.episodes if s % 3]
    assert 0 < len(good) < 9  # some demonstrations failed, and were left out
    buf = trainer.demos.buffer
    assert trainer.demos.played == 9 and trainer.demos.kept == len(good)
    assert trainer.demo_record["kept"] == len(good)
    # exactly the successful episodes' frames and actions, the buffer just big enough
    assert buf.capacity == buf.frames_written == sum(len(f) + 1 for f, _ in good)
    assert len(buf) == sum(len(a) for _, a in good)
    starts = np.cumsum([0] + [len(f) + 1 for f, _ in good])
    for (frames, actions), i in zip(good, starts, strict=False):
        np.testing.assert_array_equal(buf.frames[i : i + len(frames)], np.stack(frames))
        np.testing.assert_array_equal(buf.actions[i : i + len(actions)], actions)
    for end in starts[1:]:  # each kept episode ends on the success reward
        assert buf.rewards[end - 2] == 3.0
    after = buf.state_dict()
    assert all(np.array_equal(snap.arrays[k], after[k]) for k in after)  # untouched by training
    assert trainer.buffer.frames_written > 0 and trainer.buffer is not buf


def test_batches_mix_demos_at_demo_fraction(tmp_path):
    cfg = demo_cfg(demo_fraction=0.375, pretrain_updates=3)  # 3 of each batch of 8
    trainer = blob_trainer(tmp_path / "r", cfg)
    calls = []
    update = trainer.agent.update

    def spy(batch, n_demo=0):
        calls.append((batch, n_demo))
        return update(batch, n_demo=n_demo)

    trainer.agent.update = spy
    trainer.train(callbacks=ck())
    assert cfg.demo_batch_size == 3
    pretrain, online = calls[:3], calls[3:]
    assert online and all(n == 8 and len(b) == 8 for b, n in pretrain)  # demos alone
    demo_frames = {f.tobytes() for f in trainer.demos.buffer.frames}
    own_frames = {f.tobytes() for f in trainer.buffer.frames}
    for batch, n_demo in online:
        assert n_demo == 3 and len(batch) == 8
        assert all(o.tobytes() in demo_frames for o in batch.observations[:3])
        assert all(o.tobytes() in own_frames for o in batch.observations[3:])
    log = read_log(tmp_path / "r" / "log.csv")
    assert tuple(log[0]) == LOG_COLUMNS + DEMO_LOG_COLUMNS
    updated = [r for r in log if r["loss"] != "nan"]
    assert updated and all(0 <= float(r["demo_agreement"]) <= 1 for r in updated)


def greedy_agreement(agent, buffer):
    with torch.no_grad():
        q = agent.online(torch.from_numpy(buffer.frames)).q
    has = (buffer.flags & 1) != 0
    return float((q.argmax(1).numpy()[has] == buffer.actions[has]).mean())


@pytest.mark.parametrize("weight", [1.0, 0.0])
def test_pretraining_raises_agreement_with_the_demonstrator(tmp_path, weight):
    # the one episode never learns (learning_starts): only the pretraining's updates count;
    # the move and feature heads' losses, off, would slow the margin loss in this short budget
    cfg = demo_cfg(
        demo_episodes=8,
        pretrain_updates=200,
        episodes=1,
        batch_size=16,
        learning_starts=100,
        learning_rate=3e-3,
        move_loss_weight=0.0,
        feature_loss_weight=0.0,
        demo_loss_weight=weight,
    )
    trainer = blob_trainer(tmp_path / "r", cfg)
    initial = DQNAgent(cfg)
    initial.online.load_state_dict(trainer.agent.online.state_dict())
    trainer.train()
    assert trainer.agent.updates == 200
    before = greedy_agreement(initial, trainer.demos.buffer)
    after = greedy_agreement(trainer.agent, trainer.demos.buffer)
    if weight > 0:
        assert before < 0.5 and after >= 0.9, (before, after)
        assert trainer.demo_record["pretrain_demo_agreement"] > 0.8
    else:  # TD alone on the demonstrations does not teach their actions
        assert after < 0.5, (before, after)


@pytest.mark.parametrize("extra", [{}, {"demo_fraction": 1.0, "scenario": "A,C"}])
def test_resume_with_demos_continues_exactly(tmp_path, extra):
    cfg = demo_cfg(**extra)
    blob_trainer(tmp_path / "full", cfg).train(callbacks=ck())
    blob_trainer(tmp_path / "part", cfg.with_overrides(episodes=4)).train(callbacks=ck())
    assert (tmp_path / "part" / "demos.npz").is_file()
    # a resume never plays the demonstrations again: this demonstrator would fail
    resumed = Trainer.resume(tmp_path / "part", episodes=6, env_factory=blob_factory)
    resumed.demonstrator = None
    assert resumed.episode == 4 and resumed.demos.kept == 6
    resumed.train(callbacks=ck())
    a, b = read_log(tmp_path / "full" / "log.csv"), read_log(tmp_path / "part" / "log.csv")
    assert [r["episode"] for r in b] == [str(i) for i in range(1, 7)]
    for ra, rb in zip(a, b, strict=True):
        keys = (*DETERMINISTIC, *DEMO_LOG_COLUMNS)
        assert {k: ra[k] for k in keys} == {k: rb[k] for k in keys}
    wa = load_model(tmp_path / "full" / "model.safetensors").network.state_dict()
    wb = load_model(tmp_path / "part" / "model.safetensors").network.state_dict()
    assert all(np.array_equal(wa[k].numpy(), wb[k].numpy()) for k in wa)
    card = (tmp_path / "part" / "model.json").read_text()
    assert '"demonstrations"' in card and "--demo-episodes 6" in card


def test_resume_without_the_demo_file_is_refused(tmp_path):
    blob_trainer(tmp_path / "r", demo_cfg(episodes=2)).train(callbacks=ck())
    (tmp_path / "r" / "demos.npz").unlink()
    with pytest.raises(CheckpointError, match="no readable demonstrations"):
        Trainer.resume(tmp_path / "r", episodes=3, env_factory=blob_factory)


def test_resume_with_another_runs_demo_file_is_refused(tmp_path):
    blob_trainer(tmp_path / "r", demo_cfg(episodes=2)).train(callbacks=ck())
    blob_trainer(tmp_path / "o", demo_cfg(episodes=2, demo_episodes=9)).train(callbacks=ck())
    (tmp_path / "o" / "demos.npz").replace(tmp_path / "r" / "demos.npz")
    with pytest.raises(CheckpointError, match="another run's"):
        Trainer.resume(tmp_path / "r", episodes=3, env_factory=blob_factory)


def test_a_demonstrator_that_never_succeeds_is_refused(tmp_path):
    with pytest.raises(ConfigurationError, match="succeeded in none of 6 demonstration"):
        blob_trainer(tmp_path / "r", demo_cfg(), BlobDemonstrator(fail_every=1)).train()


def test_without_demos_the_log_and_checkpoint_are_as_before(tmp_path):
    trainer = Trainer(tiny(episodes=2), tmp_path / "r", seed=3, env_factory=blob_factory)
    trainer.train(callbacks=ck())
    assert tuple(read_log(tmp_path / "r" / "log.csv")[0]) == LOG_COLUMNS
    assert trainer.demos is None and not (tmp_path / "r" / "demos.npz").exists()


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"pretrain_updates": 5}, "pretrain_updates .5. trains on demonstrations"),
        ({"demo_episodes": 2, "demo_fraction": 0.0}, "would never be learnt from"),
        ({"demo_episodes": 2, "demo_fraction": 0.01}, "is no whole transition"),
        ({"demo_fraction": 1.5}, "demo_fraction must be a finite number in"),
        ({"demo_margin": -0.1}, "demo_margin must be a finite number >= 0"),
        ({"demo_loss_weight": float("inf")}, "demo_loss_weight must be a finite number"),
        ({"demo_episodes": -1}, "demo_episodes must be an integer >= 0"),
        ({"demo_episodes": 2.0}, "demo_episodes must be an integer"),
        ({"pretrain_updates": True}, "pretrain_updates must be an integer"),
        # a demonstration setting without demonstrations did nothing, silently
        ({"demo_fraction": 0.5}, "demo_fraction=0.5 set without demonstrations"),
        ({"demo_margin": 2.0, "demo_loss_weight": 0.5}, "demo_margin=2.0, demo_loss_weight=0.5"),
    ],
)
def test_config_refuses_bad_demo_settings(overrides, message):
    with pytest.raises(ConfigurationError, match=message):
        DQNConfig.from_preset("improved", **overrides)


def test_defaults_are_off_and_pretraining_alone_is_allowed():
    cfg = DQNConfig()
    assert (cfg.demo_episodes, cfg.pretrain_updates, cfg.demo_batch_size) == (0, 0, 0)
    only = DQNConfig(demo_episodes=3, demo_fraction=0.0, pretrain_updates=4)
    assert only.demo_batch_size == 0
    assert DQNConfig.from_json(only.to_json()) == only


def test_the_default_demonstrator_is_the_ground_truth_discrete_ibvs():
    one = make_demonstrator(DQNConfig(task="track", scope_angle_deg=30))
    assert type(one) is DiscreteIBVSPolicy and one.n_actions == 7
    assert isinstance(one.feature_source, OracleFeatureSource)
    assert one.controller.arm.scope_angle_deg == 30
    pair = make_demonstrator(DQNConfig(instruments=2))
    assert isinstance(pair, PairDiscreteIBVSPolicy) and pair.n_actions == 6
    assert isinstance(pair.feature_source, PairOracleFeatureSource)


def test_real_env_demonstrations_with_the_default_demonstrator(tmp_path):
    cfg = DQNConfig.from_preset(
        "improved",
        episodes=1,
        max_steps=8,
        learning_starts=4,
        batch_size=4,
        train_every=2,
        replay_capacity=100,
        num_threads=1,
        demo_episodes=3,
        pretrain_updates=2,
    )
    trainer = Trainer(cfg, tmp_path / "r", seed=0)
    trainer.train(callbacks=ck(1))
    assert trainer.demos.kept >= 1 and trainer.agent.updates >= 2
    buf = trainer.demos.buffer
    assert buf.rewards[buf.frames_written - 2] > 0  # the last kept episode ends in success


def test_cli_flags_set_the_fields_and_are_refused_on_resume(tmp_path, capsys):
    from lapctl.cli import _build_parser, main
    from lapctl.commands.train import _config

    args = _build_parser().parse_args(
        "train --demo-episodes 4 --demo-fraction 0.5 --demo-margin 0.6 --demo-loss-weight 2 "
        "--pretrain-updates 7".split()
    )
    cfg = _config(args)
    assert (cfg.demo_episodes, cfg.demo_fraction, cfg.demo_margin) == (4, 0.5, 0.6)
    assert (cfg.demo_loss_weight, cfg.pretrain_updates) == (2.0, 7)
    assert main(["train", "--pretrain-updates", "3", "--out", str(tmp_path / "x")]) == 2
    assert "needs demo_episodes > 0" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
    assert main(["train", "--resume", "--demo-episodes", "3", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot change on --resume" in err[0]


def test_the_progress_bar_prints_a_line_now_and_then(capsys):
    from types import SimpleNamespace

    from lapctl.commands.train import ProgressCallback

    bar = ProgressCallback()
    bar.on_training_start(SimpleNamespace(config=DQNConfig(episodes=5), episode=0))
    for done in range(1, 51):
        bar.on_demo_progress(None, "play", done, 50, {"kept": done - 1})
    for done in range(1, 201):
        figures = {"demo_loss": 0.25, "demo_agreement": 0.875}
        bar.on_demo_progress(None, "pretrain", done, 200, figures)
    bar.on_training_end(None)
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.strip()]
    assert lines == [
        "demonstrations: 25/50 played, 24 successful kept",
        "demonstrations: 50/50 played, 49 successful kept",
        "pretraining on demonstrations: 100/200 updates, margin loss 0.250, agreement 0.88",
        "pretraining on demonstrations: 200/200 updates, margin loss 0.250, agreement 0.88",
    ]
    quiet = ProgressCallback(disable=True)
    quiet.on_training_start(SimpleNamespace(config=DQNConfig(episodes=5), episode=0))
    quiet.on_demo_progress(None, "play", 25, 25, {"kept": 3})
    quiet.on_training_end(None)
    assert "demonstrations" not in capsys.readouterr().out
