"""EvalCallback(keep_best=True): the best evaluation's network, kept with its record."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from lapctl.cli import main
from lapctl.errors import CheckpointError, ConfigurationError, LapctlWarning
from lapctl.policies.dqn.callbacks import BEST_MODEL, BEST_RECORD_KEY, EvalCallback, read_best
from lapctl.policies.dqn.checkpoint import load_model, save_model
from lapctl.policies.dqn.config import DQNConfig
from lapctl.policies.dqn.network import QMoveNetwork
from lapctl.policies.dqn.trainer import read_log


class _Trainer:
    """What the callback reads of a trainer; its network changes at every episode."""

    def __init__(self, out_dir: Path, scenario: str = "A") -> None:
        self.out_dir = out_dir
        self.episode = 0
        self.total_steps = 0
        self.net = QMoveNetwork()
        self.config = DQNConfig(scenario=scenario)

    def save_snapshot(self, path: Path, meta: dict[str, str]) -> Path:
        return save_model(path, self.net, None, {"episodes": str(self.episode), **meta})


class _Scripted(EvalCallback):
    """Evaluations that return the rates given, in turn."""

    def __init__(self, rates: list[float], episodes: int = 4) -> None:
        super().__init__(every=1, episodes=episodes, keep_best=True)
        self.rates = list(rates)

    def evaluate(self, trainer):  # noqa: D102
        return self.rates.pop(0), 0.0


def _play(cb: EvalCallback, trainer: _Trainer, episodes: int) -> list[float]:
    """Run the callback over ``episodes`` episodes; the first weight of each episode's net."""
    firsts = []
    cb.on_training_start(trainer)
    for _ in range(episodes):
        trainer.episode += 1
        trainer.total_steps += 10
        with torch.no_grad():
            for p in trainer.net.parameters():
                p.add_(1.0)
        firsts.append(float(next(trainer.net.parameters()).detach().flatten()[0]))
        cb.on_episode_end(trainer, {})
    return firsts


def _first_weight(path: Path) -> float:
    return float(next(load_model(path).network.parameters()).detach().flatten()[0])


def test_the_best_evaluation_is_kept_the_first_of_equal_ones(tmp_path):
    trainer = _Trainer(tmp_path)
    firsts = _play(_Scripted([0.25, 0.75, 0.5, 0.75, 0.0]), trainer, 5)
    best = read_best(tmp_path)
    assert best is not None and (best["episode"], best["success_rate"]) == (2, 0.75)
    assert (best["eval_episodes"], best["scenario"]) == (4, "A")
    assert load_model(tmp_path / BEST_MODEL).metadata["episodes"] == "2"
    assert _first_weight(tmp_path / BEST_MODEL) == pytest.approx(firsts[1])
    # a resumed run goes on from that best: only a better evaluation replaces it
    _play(_Scripted([0.5, 0.75]), trainer, 2)
    assert read_best(tmp_path)["episode"] == 2
    _play(_Scripted([1.0]), trainer, 1)
    assert read_best(tmp_path)["episode"] == 8


def test_a_best_past_the_checkpoint_or_from_other_runs_or_evaluations_is_dropped(tmp_path):
    trainer = _Trainer(tmp_path)
    _play(_Scripted([0.25, 0.75, 0.5]), trainer, 3)  # best at episode 2
    # a resume from the checkpoint at episode 1: the best came after it, and is played again
    trainer.episode = 1
    _play(_Scripted([0.5]), trainer, 1)
    assert read_best(tmp_path)["episode"] == 2 and read_best(tmp_path)["success_rate"] == 0.5
    # a resume that evaluates on other episodes: warned, and the best starts afresh
    with pytest.warns(LapctlWarning, match="the best starts afresh"):
        _play(_Scripted([0.1], episodes=9), trainer, 1)
    assert read_best(tmp_path)["success_rate"] == 0.1
    # a new run in the folder (episode 0) does not inherit an earlier run's best
    fresh = _Trainer(tmp_path, scenario="B")
    cb = _Scripted([0.0])
    cb.on_training_start(fresh)
    assert cb.best is None and not (tmp_path / BEST_MODEL).exists()


def test_a_damaged_best_record_is_refused(tmp_path):
    path = tmp_path / BEST_MODEL
    save_model(path, QMoveNetwork(), None, {BEST_RECORD_KEY: "{not json"})
    with pytest.raises(CheckpointError, match="no valid best record"):
        read_best(tmp_path)
    record = {
        "episode": 3,
        "success_rate": "0.5",
        "eval_episodes": 4,
        "eval_seed": 0,
        "scenario": "A",
    }
    save_model(path, QMoveNetwork(), None, {BEST_RECORD_KEY: json.dumps(record)})
    with pytest.raises(CheckpointError, match="success_rate '0.5' is no number"):
        read_best(tmp_path)
    record.update(success_rate=0.5, episode=1.5)
    save_model(path, QMoveNetwork(), None, {BEST_RECORD_KEY: json.dumps(record)})
    with pytest.raises(CheckpointError, match="episode 1.5 is no whole number"):
        read_best(tmp_path)
    with pytest.raises(ConfigurationError, match="keep_best"):
        EvalCallback(keep_best="yes")  # type: ignore[arg-type]


def test_train_keep_best_flag(tmp_path, capsys):
    out = tmp_path / "run"
    base = ["train", "--episodes", "3", "--max-steps", "3", "--out", str(out), "--no-progress"]
    assert main([*base, "--threads", "1", "--keep-best"]) == 2
    assert "--keep-best keeps the best evaluation: it needs --eval-every" in capsys.readouterr().err
    assert not out.exists()
    flags = ["--threads", "1", "--eval-every", "1", "--eval-episodes", "1", "--keep-best"]
    assert main([*base, *flags]) == 0
    rows = read_log(out / "eval.csv")
    rates = [float(r["success_rate"]) for r in rows]
    best = read_best(out)
    assert best is not None and best["success_rate"] == max(rates)
    assert best["episode"] == int(rows[rates.index(max(rates))]["episode"])
    assert load_model(out / BEST_MODEL).metadata["episodes"] == str(best["episode"])


def test_eval_log_is_cut_back_to_the_checkpoint_and_cleared_for_a_new_run(tmp_path):
    header = "episode,total_steps,episodes,success_rate,mean_return\n"
    rows = "".join(f"{e},{10 * e},4,0.5,0.0\n" for e in range(1, 6))
    (tmp_path / "eval.csv").write_text(header + rows + "6,60,4,0.")  # a torn last row
    trainer = _Trainer(tmp_path)
    trainer.episode = 3  # a resume from the checkpoint at episode 3
    EvalCallback(every=1).on_training_start(trainer)
    assert [r["episode"] for r in read_log(tmp_path / "eval.csv")] == ["1", "2", "3"]
    trainer.episode = 0  # a new run in the folder
    EvalCallback(every=1).on_training_start(trainer)
    assert not (tmp_path / "eval.csv").exists()


class _ShippedTrainer(_Trainer):
    """A trainer whose online network is the shipped model, in recovery in scenario C."""

    def __init__(self, out_dir: Path) -> None:
        super().__init__(out_dir)
        from lapctl.policies.dqn.policy import DEFAULT_MODEL_PATH
        from lapctl.task import make_env

        loaded = load_model(DEFAULT_MODEL_PATH)
        self.net, self.config = loaded.network, loaded.config
        self.agent = self  # only its greedy values are asked for (q_values below)
        self.env_factory = lambda scenario: make_env("recover", "C", "discrete", 128)

    def q_values(self, frame):  # as DQNAgent.q_values
        with torch.inference_mode():
            return self.net.q_values(torch.from_numpy(frame[None].copy()))[0].double().numpy()

    def save_snapshot(self, path: Path, meta: dict[str, str] | None = None) -> Path:
        return save_model(path, self.net, self.config, {"episodes": str(self.episode)})


def test_rules_evaluate_the_network_as_lapctl_eval_plays_it(tmp_path):
    from lapctl.evaluation.episode import run_episode
    from lapctl.policies.dqn.policy import DEFAULT_MODEL_PATH, DQNController
    from lapctl.task import make_env

    trainer = _ShippedTrainer(tmp_path)
    seed, n = 504, 2  # C's starts 504 and 505: the greedy action fails both, the rules save them
    greedy = EvalCallback(every=1, episodes=n, seed=seed)
    assert greedy.evaluate(trainer)[0] == 0.0
    ruled = EvalCallback(every=1, episodes=n, seed=seed, rules=True)
    rate, _ = ruled.evaluate(trainer)
    for cb in (greedy, ruled):
        cb.on_training_end(trainer)
    assert list(tmp_path.iterdir()) == []  # the controller's snapshot is gone
    # the evaluation runner's own episodes with the same weights and seeds
    env, dqn = make_env("recover", "C", "discrete", 128), DQNController(DEFAULT_MODEL_PATH)
    played = [run_episode(env, dqn, seed + i, "recover") for i in range(n)]
    env.close()
    assert rate == sum(r.success for r in played) / n == 1.0
    with pytest.raises(ConfigurationError, match="rules"):
        EvalCallback(rules=1)  # type: ignore[arg-type]


def test_train_eval_rules_needs_eval_every(tmp_path, capsys):
    out = tmp_path / "run"
    base = ["train", "--episodes", "3", "--max-steps", "3", "--out", str(out), "--no-progress"]
    assert main([*base, "--eval-rules"]) == 2
    assert "--eval-rules is how evaluations play: it needs --eval-every" in capsys.readouterr().err
    assert not out.exists()
