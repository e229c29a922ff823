"""EvalCallback(keep_best=True): the best evaluation's network, kept with its record."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from lapctl.cli import main
from lapctl.errors import CheckpointError, ConfigurationError
from lapctl.policies.dqn.callbacks import BEST_MODEL, EvalCallback, read_best
from lapctl.policies.dqn.checkpoint import load_model, save_model
from lapctl.policies.dqn.network import QMoveNetwork
from lapctl.policies.dqn.trainer import read_log


class _Trainer:
    """What the callback reads of a trainer; its network changes at every episode."""

    def __init__(self, out_dir: Path) -> None:
        self.out_dir = out_dir
        self.episode = 0
        self.total_steps = 0
        self.net = QMoveNetwork()

    def save_snapshot(self, path: Path, meta: dict[str, str]) -> Path:
        return save_model(path, self.net, None, {"episodes": str(self.episode), **meta})


class _Scripted(EvalCallback):
    """Evaluations that return the rates given, in turn."""

    def __init__(self, rates: list[float]) -> None:
        super().__init__(every=1, episodes=4, keep_best=True)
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


def test_the_best_evaluation_is_kept_the_first_of_equal_ones(tmp_path):
    trainer = _Trainer(tmp_path)
    firsts = _play(_Scripted([0.25, 0.75, 0.5, 0.75, 0.0]), trainer, 5)
    best = read_best(tmp_path)
    assert best is not None and (best["episode"], best["success_rate"]) == (2, 0.75)
    kept = load_model(tmp_path / BEST_MODEL)
    assert kept.metadata["episodes"] == "2" and kept.metadata["eval_success_rate"] == "0.75"
    assert float(next(kept.network.parameters()).detach().flatten()[0]) == pytest.approx(firsts[1])
    # a resumed run goes on from that best: only a better evaluation replaces it
    _play(_Scripted([0.5, 0.75]), trainer, 2)
    assert read_best(tmp_path)["episode"] == 2
    _play(_Scripted([1.0]), trainer, 1)
    assert read_best(tmp_path)["episode"] == 8


def test_a_damaged_best_record_is_refused(tmp_path):
    (tmp_path / "best.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="best-model record"):
        read_best(tmp_path)
    (tmp_path / "best.json").write_text(json.dumps({"episode": 3, "success_rate": 0.5}))
    with pytest.raises(CheckpointError, match="names no best.safetensors"):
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
    rates = [float(r["success_rate"]) for r in read_log(out / "eval.csv")]
    best = read_best(out)
    assert best is not None and best["success_rate"] == max(rates)
    assert best["episode"] == 1 + rates.index(max(rates))
    assert load_model(out / BEST_MODEL).metadata["episodes"] == str(best["episode"])
