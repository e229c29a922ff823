import hashlib
import json

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium import spaces
from safetensors import safe_open
from safetensors.torch import load_file, save_file

from lapctl import _provenance
from lapctl.errors import CheckpointError, ConfigurationError
from lapctl.policies.dqn.callbacks import (
    EVAL_COLUMNS,
    Callback,
    CallbackList,
    CheckpointCallback,
    EvalCallback,
    TensorBoardCallback,
)
from lapctl.policies.dqn.checkpoint import load_model, load_training_state, save_training_state
from lapctl.policies.dqn.config import DQNConfig
from lapctl.policies.dqn.curves import load_training_log, plot_training_curves
from lapctl.policies.dqn.labels import is_hard_start
from lapctl.policies.dqn.trainer import Trainer, episode_seed, read_log


class BlobEnv(gymnasium.Env):
    """A coloured square on a 32x32 image, moved by six discrete actions.

    Actions 0/1 move it -x/+x, 2/3 -y/+y, 4/5 shrink/grow. +3 (terminate) when the
    blob is centred at the target size, -3 (terminate) when it leaves the image,
    else a shaped negative reward; truncation after ``max_steps``.
    """

    metadata = {"render_modes": []}

    def __init__(self, scenario: str = "A", max_steps: int = 12) -> None:
        self.scenario = scenario
        self.max_steps = max_steps
        self.observation_space = spaces.Box(0, 255, (32, 32, 3), np.uint8)
        self.action_space = spaces.Discrete(6)

    def _obs(self) -> np.ndarray:
        img = np.zeros((32, 32, 3), dtype=np.uint8)
        img[..., 0] = {"A": 120, "B": 60, "C": 30}[self.scenario]
        x, y, s = self.state
        img[max(16 + y - s, 0) : 16 + y + s, max(16 + x - s, 0) : 16 + x + s] = (0, 255, 0)
        return img

    def _info(self) -> dict:
        x, y, s = self.state
        return {"in_tolerance": abs(x) <= 1 and abs(y) <= 1 and s == 3, "features": [x, y, s]}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        r = self.np_random
        self.state = [int(r.integers(-6, 7)), int(r.integers(-6, 7)), int(r.integers(2, 5))]
        self.t = 0
        return self._obs(), self._info()

    def step(self, action):
        dx, dy, ds = [(-1, 0, 0), (1, 0, 0), (0, -1, 0), (0, 1, 0), (0, 0, -1), (0, 0, 1)][action]
        x, y, s = self.state
        self.state = [x + dx, y + dy, min(max(s + ds, 1), 6)]
        self.t += 1
        info = self._info()
        x, y, s = self.state
        terminated = False
        if info["in_tolerance"]:
            reward, terminated = 3.0, True
        elif abs(x) > 10 or abs(y) > 10:
            reward, terminated = -3.0, True
        else:
            reward = -(abs(x) + abs(y) + abs(s - 3)) / 20.0
        truncated = not terminated and self.t >= self.max_steps
        if terminated or truncated:
            info["success"] = bool(reward > 0)
        return self._obs(), reward, terminated, truncated, info


def tiny(**kw) -> DQNConfig:
    base = dict(
        image_size=32,
        replay_capacity=300,
        learning_starts=10,
        batch_size=8,
        train_every=2,
        target_update_every=5,
        epsilon_decay_steps=50,
        episodes=6,
    )
    base.update(kw)
    return DQNConfig.from_preset("improved", **base)


def ck(every=2, **kw):
    """The checkpoints of a run (every 2 episodes unless told)."""
    return [CheckpointCallback(every, **kw)]


def blob_factory(scenario):
    return BlobEnv(scenario)


DETERMINISTIC = (
    "episode",
    "scenario",
    "steps",
    "total_steps",
    "return",
    "success",
    "loss",
    "mean_q",
    "epsilon",
)


@pytest.mark.parametrize(
    "extra",
    [{}, {"augment_shift": 2, "scenario": "A,C"}],
    ids=["plain", "drq-shift-mix"],  # the shift's draws and the mix's resume exactly too
)
def test_training_is_deterministic_and_resume_continues_exactly(tmp_path, extra):
    full = Trainer(tiny(**extra), tmp_path / "full", seed=3, env_factory=blob_factory)
    result = full.train(callbacks=ck())
    assert result.episodes == 6 and result.updates > 0
    # interrupted after 4 episodes (the checkpoint at episode 4), then resumed to 6
    part = Trainer(tiny(episodes=4, **extra), tmp_path / "part", seed=3, env_factory=blob_factory)
    part.train(callbacks=ck())
    resumed = Trainer.resume(tmp_path / "part", episodes=6, env_factory=blob_factory)
    assert resumed.episode == 4
    resumed.train(callbacks=ck())
    a, b = read_log(tmp_path / "full" / "log.csv"), read_log(tmp_path / "part" / "log.csv")
    assert [r["episode"] for r in b] == [str(i) for i in range(1, 7)]  # appended, no duplicates
    for ra, rb in zip(a, b, strict=True):
        assert {k: ra[k] for k in DETERMINISTIC} == {k: rb[k] for k in DETERMINISTIC}
    wa = load_model(tmp_path / "full" / "model.safetensors").network.state_dict()
    wb = load_model(tmp_path / "part" / "model.safetensors").network.state_dict()
    assert all(np.array_equal(wa[k].numpy(), wb[k].numpy()) for k in wa)


def test_resume_drops_rows_logged_after_the_checkpoint(tmp_path):
    out = tmp_path / "run"
    Trainer(tiny(episodes=5), out, seed=0, env_factory=blob_factory).train(callbacks=ck())
    # the final checkpoint is at episode 5; fake a crash after episode 4 was checkpointed
    # and episode 5 logged: rewind the checkpoint by re-running to 4 in another folder
    other = tmp_path / "other"
    Trainer(
        tiny(episodes=4),
        other,
        seed=0,
        env_factory=blob_factory,
    ).train(callbacks=ck())
    with open(other / "log.csv", "a", newline="") as fh:  # a row written after the checkpoint
        fh.write(",".join(["5"] + ["0"] * 13) + "\n")
    state = load_training_state(other / "checkpoint.pt")
    assert state["counters"]["episode"] == 4
    trainer = Trainer.resume(other, episodes=5, env_factory=blob_factory)
    assert [r["episode"] for r in read_log(other / "log.csv")] == ["1", "2", "3", "4"]
    trainer.train(callbacks=ck())
    a, b = read_log(out / "log.csv"), read_log(other / "log.csv")
    assert [r["return"] for r in a] == [r["return"] for r in b]


def test_mixed_scenarios_replay_policy_and_refusals(tmp_path):
    cfg = tiny(scenario="mixed", episodes=9)
    Trainer(cfg, tmp_path / "m", seed=1, env_factory=blob_factory).train(
        callbacks=ck(3, replay=False)
    )
    log = read_log(tmp_path / "m" / "log.csv")
    assert {r["scenario"] for r in log} == {"A", "B", "C"}
    assert not list((tmp_path / "m").glob("replay-*.npz"))
    with pytest.raises(Exception, match="already holds a training run"):
        Trainer(cfg, tmp_path / "m", seed=1, env_factory=blob_factory)
    resumed = Trainer.resume(tmp_path / "m", episodes=10, env_factory=blob_factory)
    assert len(resumed.buffer) == 0  # documented: no replay contents without replay


def test_replay_file_matches_checkpoint(tmp_path):
    out = tmp_path / "r"
    trainer = Trainer(tiny(episodes=4), out, seed=0, env_factory=blob_factory)
    trainer.train(callbacks=ck())
    files = list(out.glob("replay-*.npz"))
    assert len(files) == 1
    state = load_training_state(out / "checkpoint.pt")
    assert state["replay_file"] == files[0].name
    back = Trainer.resume(out, env_factory=blob_factory)
    assert back.buffer.frames_written == trainer.buffer.frames_written
    assert np.array_equal(back.buffer.frames, trainer.buffer.frames)


def test_tensorboard_and_curves(tmp_path):
    runs = []
    for seed in (0, 1):
        out = tmp_path / f"s{seed}"
        cfg = tiny(episodes=8, learning_starts=1000)
        Trainer(cfg, out, seed=seed, env_factory=blob_factory).train(
            callbacks=[*ck(), TensorBoardCallback()]
        )
        assert list((out / "tb").glob("events.*"))
        runs.append(out)
    log = load_training_log(runs[0])
    assert log.episodes.tolist() == list(range(1, 9))
    png = plot_training_curves(runs, tmp_path / "fig8.png", window=4, title="t")
    assert png.stat().st_size > 1000
    with pytest.raises(Exception, match="at least 100 episodes"):
        plot_training_curves(runs, tmp_path / "x.png")
    # labelled groups (presets, say) in one figure
    both = plot_training_curves({"one": runs[:1], "two": runs}, tmp_path / "both.png", window=4)
    assert both.stat().st_size > png.stat().st_size // 2
    with pytest.raises(ConfigurationError, match="at least one run for 'two'"):
        plot_training_curves({"one": runs, "two": []}, tmp_path / "y.png", window=4)
    # the format follows the suffix; one matplotlib cannot write is refused before any plotting
    svg = plot_training_curves(runs, tmp_path / "fig8.svg", window=4)
    assert svg.read_bytes().lstrip().startswith(b"<?xml")
    with pytest.raises(ConfigurationError, match=r"must end in one of .*\.png"):
        plot_training_curves(runs, tmp_path / "fig8.txt", window=4)
    assert not list(tmp_path.glob(".fig8*")) and not (tmp_path / "fig8.txt").exists()


def test_smoke_on_the_real_env_with_resume(tmp_path):
    out = tmp_path / "real"
    cfg = DQNConfig.from_preset(
        "improved",
        episodes=2,
        max_steps=6,
        learning_starts=4,
        batch_size=4,
        train_every=1,
        replay_capacity=100,
        num_threads=1,
    )
    first = Trainer(cfg, out, seed=0).train(callbacks=ck(1))
    assert first.episodes == 2 and first.updates > 0
    resumed = Trainer.resume(out, episodes=3)
    assert resumed.episode == 2 and resumed.total_steps == first.total_steps
    second = resumed.train(callbacks=ck())
    assert second.episodes == 3 and second.total_steps > first.total_steps
    assert second.updates > first.updates
    log = read_log(out / "log.csv")
    assert [r["episode"] for r in log] == ["1", "2", "3"]
    assert all(1 <= int(r["steps"]) <= 6 for r in log)
    assert load_model(out / "model.safetensors").network.n_actions == 6


def test_run_stopped_before_its_first_checkpoint_can_start_over(tmp_path):
    out = tmp_path / "early"
    out.mkdir()
    (out / "log.csv").write_text("episode\n1\n")  # what an interrupted first episode leaves
    cfg = tiny(episodes=2)
    Trainer(cfg, out, seed=0, env_factory=blob_factory).train(callbacks=ck())
    assert len(read_log(out / "log.csv")) == 2


class SeedRecordingBlobEnv(BlobEnv):
    """BlobEnv that remembers the seeds it was reset with."""

    seeds: list = []

    def reset(self, *, seed=None, options=None):
        SeedRecordingBlobEnv.seeds.append(seed)
        return super().reset(seed=seed, options=options)


def test_failed_starts_are_replayed_and_resume_stays_exact(tmp_path):
    cfg = tiny(episodes=12, failed_start_replay=0.5, epsilon_end=1.0, epsilon_start=1.0)
    SeedRecordingBlobEnv.seeds = []
    full = Trainer(cfg, tmp_path / "full", seed=1, env_factory=SeedRecordingBlobEnv)
    full.train(callbacks=ck())
    seen = list(SeedRecordingBlobEnv.seeds)
    log = read_log(tmp_path / "full" / "log.csv")
    replayed = [i for i, s in enumerate(seen) if s != episode_seed(1, i)[0]]
    assert replayed and full.replayed_starts == len(replayed)
    for i in replayed:  # a replayed start is the seed of an earlier episode that failed
        earlier = [t for t, r in zip(seen[:i], log[:i], strict=True) if r["success"] == "0"]
        assert seen[i] in earlier
    # interrupted at episode 6 and resumed: the same episodes, the same replays
    part = Trainer(
        cfg.with_overrides(episodes=6),
        tmp_path / "part",
        seed=1,
        env_factory=SeedRecordingBlobEnv,
    )
    SeedRecordingBlobEnv.seeds = []
    part.train(callbacks=ck())
    Trainer.resume(tmp_path / "part", episodes=12, env_factory=SeedRecordingBlobEnv).train(
        callbacks=ck()
    )
    assert SeedRecordingBlobEnv.seeds == seen
    b = read_log(tmp_path / "part" / "log.csv")
    assert [{k: r[k] for k in DETERMINISTIC} for r in log] == [
        {k: r[k] for k in DETERMINISTIC} for r in b
    ]
    for bad in (-0.1, 1.0, float("nan")):
        with pytest.raises(ConfigurationError, match="failed_start_replay"):
            tiny(failed_start_replay=bad)
    # switched on when resuming a run that had it off
    off = Trainer(tiny(episodes=2), tmp_path / "off", seed=1, env_factory=blob_factory)
    off.train(callbacks=ck())
    on = Trainer.resume(
        tmp_path / "off",
        episodes=4,
        env_factory=blob_factory,
        failed_start_replay=0.3,
    )
    assert on.config.failed_start_replay == 0.3


def test_resume_can_fine_tune_on_another_scenario(tmp_path):
    Trainer(
        tiny(episodes=3, scenario="mixed"), tmp_path / "r", seed=2, env_factory=blob_factory,
    ).train(callbacks=ck())  # fmt: skip
    tuned = Trainer.resume(tmp_path / "r", episodes=6, env_factory=blob_factory, scenario="C")
    assert tuned.config.scenario == "C"
    tuned.train(callbacks=ck())
    log = read_log(tmp_path / "r" / "log.csv")
    assert [r["scenario"] for r in log][3:] == ["C", "C", "C"]
    assert {r["scenario"] for r in log[:3]} != {"C"}  # drawn per episode before
    with pytest.raises(ConfigurationError, match="scenario"):
        Trainer.resume(tmp_path / "r", episodes=7, env_factory=blob_factory, scenario="E")
    # the card's command tells the chain: started mixed for 3, fine-tuned on C to 6 ...
    out = tmp_path / "r"
    first, second = json.loads((out / "model.json").read_text())["command"].split("; then ")
    assert "--scenario mixed" in first and "--episodes 3 " in first
    assert second == f"lapctl train --resume --out {out} --episodes 6 --scenario C"
    # ... and the history survives a further resume (kept in the checkpoint)
    again = Trainer.resume(out, episodes=7, env_factory=blob_factory, failed_start_replay=0.5)
    again.train(callbacks=ck())
    chain = json.loads((out / "model.json").read_text())["command"].split("; then ")
    assert chain[:2] == [first, second]
    assert chain[2] == f"lapctl train --resume --out {out} --episodes 7 --failed-start-replay 0.5"


def test_feature_loss_run_stores_features_and_saves_table1_network(tmp_path):
    cfg = tiny(feature_loss_weight=1.0, episodes=3)
    trainer = Trainer(cfg, tmp_path / "f", seed=2, env_factory=blob_factory)
    trainer.train(callbacks=ck())
    stored = trainer.buffer.features[: trainer.buffer.frames_written]
    assert np.isfinite(stored).all()
    # (x - 0) / 0.9 of the blob's integer position: multiples of 1 / 0.9
    x = stored[:, 0] * 0.9
    np.testing.assert_allclose(x, np.round(x), atol=1e-5)
    assert trainer.agent.feature_head is not None
    model = load_model(tmp_path / "f" / "model.safetensors")
    assert model.network.parameter_count() == trainer.agent.online.parameter_count()
    resumed = Trainer.resume(tmp_path / "f", episodes=4, env_factory=blob_factory)
    torch_equal = [
        (a == b).all().item()
        for a, b in zip(
            resumed.agent.feature_head.parameters(),
            trainer.agent.feature_head.parameters(),
            strict=True,
        )
    ]
    assert all(torch_equal)


def test_random_warmup_acts_at_random_until_learning_starts(tmp_path):
    calls = []
    cfg = tiny(
        random_warmup=True, epsilon_start=0.0, epsilon_end=0.0, learning_starts=15, episodes=3
    )
    trainer = Trainer(cfg, tmp_path / "w", seed=1, env_factory=blob_factory)
    act = trainer.agent.act

    def spy(frame, epsilon, rng):
        calls.append((trainer.total_steps, epsilon))
        return act(frame, epsilon, rng)

    trainer.agent.act = spy
    trainer.train(callbacks=ck())
    assert all(eps == 1.0 for step, eps in calls if step < 15)
    assert all(eps == 0.0 for step, eps in calls if step >= 15)
    assert any(step >= 15 for step, _ in calls)


def test_snapshots_keep_stages_of_the_run_and_may_change_on_resume(tmp_path):
    out = tmp_path / "snap"
    cfg = tiny(episodes=4, feature_loss_weight=0.0)
    Trainer(cfg, out, seed=0, env_factory=blob_factory).train(callbacks=ck(snapshot_every=2))
    assert sorted(p.name for p in (out / "snapshots").iterdir()) == [
        "ep2.safetensors",
        "ep4.safetensors",
    ]
    ep2, ep4 = (load_model(out / "snapshots" / f"ep{n}.safetensors") for n in (2, 4))
    final = load_model(out / "model.safetensors")
    assert ep4.metadata["episodes"] == "4" and ep2.metadata["episodes"] == "2"
    card = json.loads((out / "model.json").read_text())  # the stage records its counts
    assert ep4.metadata["updates"] == str(card["updates"]) > "0"
    assert ep4.metadata["total_steps"] == str(card["total_steps"])
    assert int(ep2.metadata["updates"]) < card["updates"]
    for name, tensor in final.network.state_dict().items():
        assert torch.equal(ep4.network.state_dict()[name], tensor)  # the last stage is final
    assert any(  # the run learnt between the two stages
        not torch.equal(ep2.network.state_dict()[k], v)
        for k, v in final.network.state_dict().items()
    )
    resumed = Trainer.resume(out, episodes=6, env_factory=blob_factory)
    assert resumed.resume_changes == []  # nothing the run learns changed
    resumed.train(callbacks=ck(snapshot_every=1))
    assert sorted(p.name for p in (out / "snapshots").iterdir()) == [
        f"ep{n}.safetensors" for n in (2, 4, 5, 6)
    ]
    with pytest.raises(ConfigurationError, match="snapshot_every"):
        CheckpointCallback(snapshot_every=-1)


class BorderBlobEnv(BlobEnv):
    """BlobEnv whose features are in the real env's scale, so that some starts are hard.

    A start is hard (``is_hard_start``) when the blob is large (s = 4) and 5 or
    more pixels off centre. Records the ``(seed, features)`` of the reset each
    episode starts from (the last one before its first step).
    """

    starts: list = []

    def _info(self) -> dict:
        info = super()._info()
        x, y, s = self.state
        info["features"] = [x * 0.18, y * 0.18, 0.15 + (s - 3) * 0.08]
        return info

    def reset(self, *, seed=None, options=None):
        self._pending = seed
        self._stepped = False
        return super().reset(seed=seed, options=options)

    def step(self, action):
        if not self._stepped:
            BorderBlobEnv.starts.append((self._pending, self._info()))
            self._stepped = True
        return super().step(action)


def test_hard_starts_draw_large_markers_near_the_border_and_resume_exactly(tmp_path):
    cfg = tiny(episodes=16, hard_start_fraction=0.5)
    BorderBlobEnv.starts = []
    full = Trainer(cfg, tmp_path / "full", seed=4, env_factory=BorderBlobEnv)
    full.train(callbacks=ck())
    starts = list(BorderBlobEnv.starts)
    assert len(starts) == 16
    drawn = [i for i, (s, _) in enumerate(starts) if s != episode_seed(4, i)[0]]
    # about half the episodes drew a hard start, and every drawn start is hard
    assert 3 <= len(drawn) <= 13 and full.hard_starts == len(drawn)
    assert all(is_hard_start(starts[i][1]) for i in drawn)
    uniform = [i for i in range(16) if i not in drawn]
    assert not all(is_hard_start(starts[i][1]) for i in uniform)
    card = json.loads((tmp_path / "full" / "model.json").read_text())
    assert card["hard_starts"] == len(drawn) and "--hard-starts 0.5" in card["command"]
    # interrupted and resumed: the same starts
    part = Trainer(
        cfg.with_overrides(episodes=8), tmp_path / "part", seed=4, env_factory=BorderBlobEnv,
    )  # fmt: skip
    BorderBlobEnv.starts = []
    part.train(callbacks=ck())
    resumed = Trainer.resume(tmp_path / "part", episodes=16, env_factory=BorderBlobEnv)
    resumed.train(callbacks=ck())
    assert [s for s, _ in BorderBlobEnv.starts] == [s for s, _ in starts]
    assert resumed.hard_starts == full.hard_starts
    # off: every episode starts from its own seed
    BorderBlobEnv.starts = []
    Trainer(tiny(episodes=4), tmp_path / "off", seed=4, env_factory=BorderBlobEnv).train(
        callbacks=ck()
    )
    assert [s for s, _ in BorderBlobEnv.starts] == [episode_seed(4, i)[0] for i in range(4)]
    # with failed-start replay too, the hard-start draw comes second and wins
    both = tiny(episodes=8, hard_start_fraction=1.0, failed_start_replay=0.5,
                epsilon_start=1.0, epsilon_end=1.0)  # fmt: skip
    BorderBlobEnv.starts = []
    t = Trainer(both, tmp_path / "both", seed=4, env_factory=BorderBlobEnv)
    t.train(callbacks=ck())
    assert t.hard_starts == 8 and all(is_hard_start(i) for _, i in BorderBlobEnv.starts)
    with pytest.raises(ConfigurationError, match="recover task"):
        tiny(hard_start_fraction=0.3, task="track")
    for bad in (-0.1, 1.5, float("nan"), "half"):
        with pytest.raises(ConfigurationError, match="hard_start_fraction"):
            tiny(hard_start_fraction=bad)


def test_init_from_starts_the_networks_from_a_model_and_records_it(tmp_path):
    Trainer(tiny(episodes=3), tmp_path / "base", seed=1, env_factory=blob_factory).train(
        callbacks=ck()
    )
    model = tmp_path / "base" / "model.safetensors"
    weights = load_model(model).network.state_dict()
    tuned = Trainer(
        tiny(episodes=5, epsilon_start=0.05, learning_rate=1e-4), tmp_path / "tuned", seed=2,
        env_factory=blob_factory, init_from=model,
    )  # fmt: skip
    for net in (tuned.agent.online, tuned.agent.target):
        state = net.state_dict()
        assert all(torch.equal(state[k].cpu(), weights[k]) for k in weights)
    fresh = Trainer(tiny(), tmp_path / "fresh", seed=2, env_factory=blob_factory)
    assert not torch.equal(
        fresh.agent.online.state_dict()["q_head.0.weight"].cpu(), weights["q_head.0.weight"]
    )
    tuned.train(callbacks=ck())
    digest = hashlib.sha256(model.read_bytes()).hexdigest()
    run = json.loads((tmp_path / "tuned" / "config.json").read_text())
    assert run["init_from"] == {"path": str(model), "sha256": digest}
    card = json.loads((tmp_path / "tuned" / "model.json").read_text())
    assert card["init_from"]["sha256"] == digest and f"--init-from {model}" in card["command"]
    # a resumed run keeps the record (from its checkpoint) and its own weights
    again = Trainer.resume(tmp_path / "tuned", episodes=6, env_factory=blob_factory)
    assert again.init_from == run["init_from"]
    # the checkpoint of a run works as a source too
    from_ckpt = Trainer(
        tiny(), tmp_path / "ck", seed=2, env_factory=blob_factory,
        init_from=tmp_path / "base" / "checkpoint.pt",
    )  # fmt: skip
    assert from_ckpt.init_from["path"].endswith("checkpoint.pt")
    # another architecture, a corrupt file, a missing one: CheckpointError, nothing written
    for bad_cfg, source, message in (
        (tiny(task="track"), model, "another architecture"),
        (tiny(image_size=64), model, "another architecture"),
    ):
        with pytest.raises(CheckpointError, match=message):
            Trainer(bad_cfg, tmp_path / "bad", seed=0, env_factory=blob_factory, init_from=source)
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00{not json}")
    with pytest.raises(CheckpointError):
        Trainer(tiny(), tmp_path / "bad2", seed=0, env_factory=blob_factory, init_from=junk)
    with pytest.raises(CheckpointError):
        Trainer(tiny(), tmp_path / "bad3", seed=0, init_from=tmp_path / "missing.safetensors")
    assert not any((tmp_path / name).exists() for name in ("bad", "bad2", "bad3"))


def test_the_card_names_the_commit_the_run_started_from(tmp_path, monkeypatch):
    monkeypatch.setattr(_provenance, "git_commit", lambda: "a" * 40)
    trainer = Trainer(tiny(episodes=2), tmp_path / "c", seed=0, env_factory=blob_factory)
    # HEAD moves while the run trains (a commit made beside a long run)
    monkeypatch.setattr(_provenance, "git_commit", lambda: "b" * 40)
    trainer.train(callbacks=ck())
    card = json.loads((tmp_path / "c" / "model.json").read_text())
    assert card["git_commit"] == "a" * 40
    assert card["git_commits"] == [{"at_episode": 0, "git_commit": "a" * 40}]
    assert load_model(tmp_path / "c" / "model.safetensors").metadata["git_commit"] == "a" * 40
    # a resume at another commit keeps the first and adds its own; at the same one, nothing
    Trainer.resume(tmp_path / "c", episodes=3, env_factory=blob_factory).train(callbacks=ck())
    card = json.loads((tmp_path / "c" / "model.json").read_text())
    assert card["git_commit"] == "b" * 40
    assert card["git_commits"] == [
        {"at_episode": 0, "git_commit": "a" * 40},
        {"at_episode": 2, "git_commit": "b" * 40},
    ]
    Trainer.resume(tmp_path / "c", episodes=4, env_factory=blob_factory, git_commit="b" * 40).train(
        callbacks=ck()
    )
    assert json.loads((tmp_path / "c" / "model.json").read_text())["git_commits"][-1] == {
        "at_episode": 2,
        "git_commit": "b" * 40,
    }
    # a checkpoint whose commit list is not a list of records is a damaged checkpoint
    state = load_training_state(tmp_path / "c" / "checkpoint.pt")
    for bad in ('["abc"]', '{"git_commit": "abc"}'):
        save_training_state(tmp_path / "c" / "checkpoint.pt", {**state, "code_commits": bad})
        with pytest.raises(CheckpointError, match="code_commits is not a list of records"):
            Trainer.resume(tmp_path / "c", episodes=5, env_factory=blob_factory)


# ------------------------------------------------------------------ callbacks
class Recorder(Callback):
    def __init__(self, stop_after=None):
        self.calls, self.stop_after = [], stop_after

    def on_training_start(self, trainer):
        self.calls.append(("start", trainer.episode))

    def on_episode_end(self, trainer, row):
        self.calls.append(("episode", row["episode"]))
        return self.stop_after is None or trainer.episode < self.stop_after

    def on_training_end(self, trainer):
        self.calls.append(("end", trainer.episode))


def test_callbacks_are_called_in_order_and_can_stop_the_run(tmp_path):
    rec = Recorder(stop_after=2)
    result = Trainer(tiny(episodes=5), tmp_path / "s", seed=0, env_factory=blob_factory).train(
        callbacks=[rec, CheckpointCallback(every=10)]
    )
    assert rec.calls == [("start", 0), ("episode", 1), ("episode", 2), ("end", 2)]
    assert result.episodes == 2 and result.checkpoint_path == tmp_path / "s" / "checkpoint.pt"
    # the checkpoint written at the end (not due at episode 2) resumes the stopped run
    assert Trainer.resume(tmp_path / "s", env_factory=blob_factory).episode == 2
    with pytest.raises(ConfigurationError, match="Callback"):
        CallbackList([object()])
    for bad in (dict(every=0), dict(replay=1), dict(snapshot_every=-1)):
        with pytest.raises(ConfigurationError):
            CheckpointCallback(**bad)


def test_without_a_checkpoint_callback_nothing_is_checkpointed(tmp_path):
    result = Trainer(tiny(episodes=2), tmp_path, seed=0, env_factory=blob_factory).train()
    assert result.checkpoint_path is None and not (tmp_path / "checkpoint.pt").exists()
    assert (tmp_path / "model.safetensors").is_file()


def test_evaluation_writes_eval_csv_and_changes_nothing_the_run_learns(tmp_path):
    plain = Trainer(tiny(), tmp_path / "plain", seed=5, env_factory=blob_factory)
    plain.train(callbacks=[CheckpointCallback(2)])
    ev = EvalCallback(every=3, episodes=4)
    evaluated = Trainer(tiny(), tmp_path / "eval", seed=5, env_factory=blob_factory)
    evaluated.train(callbacks=[CheckpointCallback(2), ev])
    a, b = read_log(tmp_path / "plain" / "log.csv"), read_log(tmp_path / "eval" / "log.csv")
    assert [[r[k] for k in DETERMINISTIC] for r in a] == [[r[k] for k in DETERMINISTIC] for r in b]
    evals = read_log(tmp_path / "eval" / "eval.csv")
    assert list(evals[0]) == list(EVAL_COLUMNS)
    assert [r["episode"] for r in evals] == ["3", "6"]
    assert all(r["episodes"] == "4" and 0.0 <= float(r["success_rate"]) <= 1.0 for r in evals)
    assert [e for e, _, _ in ev.results] == [3, 6]
    # the same seeds each time: evaluating the same weights twice gives the same figures
    assert ev.evaluate(evaluated) == ev.evaluate(evaluated)
    # a target success rate stops the run at the first evaluation that reaches it
    stop = EvalCallback(every=1, episodes=2, stop_at_success_rate=0.0)
    stopped = Trainer(tiny(), tmp_path / "stop", seed=5, env_factory=blob_factory)
    assert stopped.train(callbacks=[stop]).episodes == 1
    for bad in (dict(every=0), dict(episodes=0), dict(stop_at_success_rate=1.5)):
        with pytest.raises(ConfigurationError):
            EvalCallback(**bad)


def test_configs_of_earlier_versions_load_and_refuse_removed_features(tmp_path):
    old = DQNConfig().to_dict()
    old.update(
        checkpoint_every=50,
        checkpoint_replay=False,
        snapshot_every=500,
        tensorboard=False,
        prioritized_replay=False,
        priority_alpha=0.6,
        priority_beta_start=0.4,
        priority_beta_steps=20000,
        priority_epsilon=0.01,
    )
    assert DQNConfig.from_dict(old) == DQNConfig()
    with pytest.raises(ConfigurationError, match="prioritized_replay"):
        DQNConfig.from_dict({**old, "prioritized_replay": True})
    with pytest.raises(ConfigurationError, match="unknown DQN config field"):
        DQNConfig.from_preset("paper", prioritized_replay=False)  # not a field any more
    # a model file whose stored config asks for prioritised replay is refused as such
    Trainer(tiny(episodes=1), tmp_path / "r", seed=0, env_factory=blob_factory).train()
    model = tmp_path / "r" / "model.safetensors"
    with safe_open(str(model), "pt") as fh:
        meta = dict(fh.metadata())
    cfg = json.loads(meta["config"])
    meta["config"] = json.dumps({**cfg, "prioritized_replay": True})
    save_file(load_file(str(model)), str(tmp_path / "per.safetensors"), metadata=meta)
    with pytest.raises(CheckpointError, match="prioritized_replay"):
        load_model(tmp_path / "per.safetensors")
    meta["config"] = json.dumps({**cfg, "prioritized_replay": False, "snapshot_every": 500})
    save_file(load_file(str(model)), str(tmp_path / "old.safetensors"), metadata=meta)
    assert load_model(tmp_path / "old.safetensors").config == tiny(episodes=1)
