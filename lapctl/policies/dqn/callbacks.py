"""What happens around the training loop: checkpoints, snapshots, evaluation, TensorBoard.

:meth:`Trainer.train <lapctl.policies.dqn.trainer.Trainer.train>` calls each callback
at the start, after every episode (``False`` stops the run) and at the end, as
Stable-Baselines3 does. They never touch the trainer's random streams.
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from lapctl._files import atomic_write_text
from lapctl._validation import check_int, finite
from lapctl.errors import CheckpointError, ConfigurationError, MissingDependencyError
from lapctl.policies.dqn.config import draw_scenario

if TYPE_CHECKING:
    from lapctl.policies.dqn.trainer import Trainer

__all__ = [
    "Callback",
    "CallbackList",
    "CheckpointCallback",
    "EvalCallback",
    "TensorBoardCallback",
    "EVAL_COLUMNS",
    "BEST_MODEL",
    "read_best",
]


class Callback:
    """The protocol of a training callback; every hook does nothing by default."""

    def on_training_start(self, trainer: Trainer) -> None:
        """Called once before the first episode of this call to ``train``."""

    def on_episode_end(self, trainer: Trainer, row: dict[str, Any]) -> bool:
        """Called after each episode with its ``log.csv`` row; ``False`` stops the run."""
        return True

    def on_training_end(self, trainer: Trainer) -> None:
        """Called once after the last episode (also when a callback stopped the run)."""


class CallbackList(Callback):
    """Several callbacks called in order; the run stops when any asks to."""

    def __init__(self, callbacks: Sequence[Callback]) -> None:
        for cb in callbacks:
            if not isinstance(cb, Callback):
                raise ConfigurationError(f"callbacks must be Callback objects, got {cb!r}")
        self.callbacks = list(callbacks)

    def on_training_start(self, trainer: Trainer) -> None:  # noqa: D102
        for cb in self.callbacks:
            cb.on_training_start(trainer)

    def on_episode_end(self, trainer: Trainer, row: dict[str, Any]) -> bool:  # noqa: D102
        go_on = True
        for cb in self.callbacks:
            go_on = cb.on_episode_end(trainer, row) is not False and go_on
        return go_on

    def on_training_end(self, trainer: Trainer) -> None:  # noqa: D102
        for cb in self.callbacks:
            cb.on_training_end(trainer)


class CheckpointCallback(Callback):
    """Checkpoint the run every ``every`` episodes and at the end; keep snapshots.

    Args:
        every: Episodes between two checkpoints (one is always written at the end).
        replay: Store the replay buffer with each checkpoint, so that a resume
            continues exactly.
        snapshot_every: Also keep the online network every this many episodes as
            ``snapshots/ep<episode>.safetensors``; 0: none.
    """

    def __init__(self, every: int = 100, replay: bool = True, snapshot_every: int = 0) -> None:
        self.every = check_int(every, "checkpoint every", 1)
        if not isinstance(replay, bool):
            raise ConfigurationError(f"replay must be True or False, got {replay!r}")
        self.replay = replay
        self.snapshot_every = check_int(snapshot_every, "snapshot_every", 0)
        self._saved_at: int | None = None

    def on_episode_end(self, trainer: Trainer, row: dict[str, Any]) -> bool:  # noqa: D102
        if self.snapshot_every and trainer.episode % self.snapshot_every == 0:
            trainer.save_snapshot()
        if trainer.episode % self.every == 0:
            trainer.save_checkpoint(replay=self.replay)
            self._saved_at = trainer.episode
        return True

    def on_training_end(self, trainer: Trainer) -> None:  # noqa: D102
        if self._saved_at != trainer.episode:
            trainer.save_checkpoint(replay=self.replay)
            self._saved_at = trainer.episode


#: The file of :class:`EvalCallback`'s ``keep_best`` in the run folder (with ``best.json``).
BEST_MODEL = "best.safetensors"


def read_best(folder: str | os.PathLike[str]) -> dict[str, Any] | None:
    """The run's ``best.json`` (:class:`EvalCallback`'s ``keep_best``), or ``None`` if it has none.

    Raises:
        CheckpointError: A ``best.json`` that is not the callback's, or whose
            ``best.safetensors`` is missing.
    """
    path = Path(folder) / "best.json"
    if not path.exists():
        return None
    try:
        best = json.loads(path.read_text())
        rate = float(best["success_rate"])
        int(best["episode"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise CheckpointError(f"{path} is not a best-model record: {exc}") from exc
    if not (0.0 <= rate <= 1.0) or not (Path(folder) / BEST_MODEL).is_file():
        raise CheckpointError(f"{path} names no {BEST_MODEL} with a success rate in [0, 1]")
    return dict(best)


#: Columns of ``eval.csv`` (:class:`EvalCallback`), one row per evaluation.
EVAL_COLUMNS: tuple[str, ...] = (
    "episode",
    "total_steps",
    "episodes",
    "success_rate",
    "mean_return",
)


class EvalCallback(Callback):
    """Evaluate the greedy online network every ``every`` episodes; append to ``eval.csv``.

    Each evaluation plays ``episodes`` greedy episodes with the seeds ``seed``,
    ``seed + 1``, ... in the run's scenario (a mix's scenarios in turn,
    :func:`~lapctl.policies.dqn.config.draw_scenario`: ``"mixed"`` A, B, C, A, ...), on
    envs of ``env_factory`` (default: the trainer's, so a ``randomize`` run's D
    episodes are randomised here too); training stops once the
    success rate reaches ``stop_at_success_rate`` (``None``: never).

    With ``keep_best``, the network of the best evaluation so far (the first
    of equal ones) is kept as ``best.safetensors`` in the run folder, and
    ``best.json`` says its episode and success rate; a resumed run goes on from
    that best. Training seldom settles on its best stage (a DQN's greedy policy
    changes with small changes of its values), so this keeps the stage to
    evaluate on fresh seeds afterwards: these evaluation seeds chose it.
    """

    def __init__(
        self,
        every: int = 100,
        episodes: int = 20,
        seed: int = 10**9,
        stop_at_success_rate: float | None = None,
        env_factory: Callable[[str], Any] | None = None,
        keep_best: bool = False,
    ) -> None:
        if not isinstance(keep_best, bool):
            raise ConfigurationError(f"keep_best must be True or False, got {keep_best!r}")
        self.keep_best = keep_best
        self.every = check_int(every, "eval every", 1)
        self.episodes = check_int(episodes, "eval episodes", 1)
        self.seed = check_int(seed, "eval seed", 0)
        self.stop_at_success_rate = (
            None
            if stop_at_success_rate is None
            else finite(
                stop_at_success_rate, "stop_at_success_rate", 0.0, high=1.0, numbers_only=True
            )
        )
        self.env_factory = env_factory
        self._envs: dict[str, Any] = {}
        #: ``(episode, success_rate, mean_return)`` of every evaluation of this call.
        self.results: list[tuple[int, float, float]] = []
        #: ``keep_best``: the best evaluation so far (``best.json``'s contents), or ``None``.
        self.best: dict[str, Any] | None = None

    def on_training_start(self, trainer: Trainer) -> None:  # noqa: D102
        if self.keep_best:  # a resumed run goes on from its best
            self.best = read_best(trainer.out_dir)

    def evaluate(self, trainer: Trainer) -> tuple[float, float]:
        """Success rate and mean return of the greedy online network now."""
        successes, returns = 0, []
        for i in range(self.episodes):
            scenario = draw_scenario(trainer.config.scenario, i)
            if scenario not in self._envs:
                self._envs[scenario] = (self.env_factory or trainer.env_factory)(scenario)
            env = self._envs[scenario]
            obs, info = env.reset(seed=self.seed + i)
            total, terminated, truncated, reward = 0.0, False, False, 0.0
            while not (terminated or truncated):
                action = int(np.argmax(trainer.agent.q_values(obs)))
                obs, reward, terminated, truncated, info = env.step(action)
                total += float(reward)
            successes += int(bool(info.get("success", terminated and reward > 0)))
            returns.append(total)
        return successes / self.episodes, math.fsum(returns) / self.episodes

    def on_episode_end(self, trainer: Trainer, row: dict[str, Any]) -> bool:  # noqa: D102
        if trainer.episode % self.every:
            return True
        rate, mean_return = self.evaluate(trainer)
        self.results.append((trainer.episode, rate, mean_return))
        path = trainer.out_dir / "eval.csv"
        new = not path.exists()
        with path.open("a", newline="") as fh:
            writer = csv.writer(fh, lineterminator="\n")
            if new:
                writer.writerow(EVAL_COLUMNS)
            writer.writerow(
                [trainer.episode, trainer.total_steps, self.episodes, rate, round(mean_return, 6)]
            )
        if self.keep_best and (self.best is None or rate > self.best["success_rate"]):
            self._keep(trainer, rate, mean_return)
        return self.stop_at_success_rate is None or rate < self.stop_at_success_rate

    def _keep(self, trainer: Trainer, rate: float, mean_return: float) -> None:
        best = {
            "model": BEST_MODEL,
            "episode": trainer.episode,
            "total_steps": trainer.total_steps,
            "success_rate": rate,
            "mean_return": round(mean_return, 6),
            "eval_episodes": self.episodes,
            "eval_seed": self.seed,
        }
        # the weights first: best.json never names weights that are not there yet
        trainer.save_snapshot(trainer.out_dir / BEST_MODEL, {"eval_success_rate": str(rate)})
        atomic_write_text(trainer.out_dir / "best.json", json.dumps(best, indent=2) + "\n")
        self.best = best

    def on_training_end(self, trainer: Trainer) -> None:  # noqa: D102
        for env in self._envs.values():
            env.close()
        self._envs.clear()


class TensorBoardCallback(Callback):
    """Write each episode's log figures as TensorBoard scalars in ``<run>/tb/``."""

    #: Columns of the log row that are not written as scalars (counters, labels, clock).
    _SKIP = frozenset({"episode", "scenario", "steps", "total_steps", "success", "wall_s"})

    def __init__(self) -> None:
        self._writer: Any = None

    def on_training_start(self, trainer: Trainer) -> None:  # noqa: D102
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError as exc:
            raise MissingDependencyError("tensorboard", "tensorboard") from exc
        self._writer = SummaryWriter(
            log_dir=str(trainer.out_dir / "tb"), purge_step=trainer.episode + 1
        )

    def on_episode_end(self, trainer: Trainer, row: dict[str, Any]) -> bool:  # noqa: D102
        step = int(row["episode"])
        for key in row.keys() - self._SKIP:
            value = float(row[key])
            if not math.isnan(value):
                self._writer.add_scalar(f"train/{key}", value, step)
        return True

    def on_training_end(self, trainer: Trainer) -> None:  # noqa: D102
        if self._writer is not None:
            self._writer.close()
            self._writer = None
