"""What happens around the training loop: checkpoints, snapshots, evaluation, TensorBoard.

:meth:`Trainer.train <lapctl.policies.dqn.trainer.Trainer.train>` calls each callback
at the start, while demonstrations are played and learnt (``demo_episodes``),
after every episode (``False`` stops the run) and at the end, as
Stable-Baselines3 does. They never touch the trainer's random streams.
"""

from __future__ import annotations

import csv
import json
import math
import os
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from lapctl._files import atomic_write_text
from lapctl._validation import check_int, finite
from lapctl.errors import (
    CheckpointError,
    ConfigurationError,
    LapctlWarning,
    MissingDependencyError,
)
from lapctl.policies.dqn.config import draw_scenario
from lapctl.policies.dqn.labels import episode_success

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
    "BEST_RECORD_KEY",
    "read_best",
]


class Callback:
    """The protocol of a training callback; every hook does nothing by default."""

    def on_training_start(self, trainer: Trainer) -> None:
        """Called once before the first episode of this call to ``train``."""

    def on_episode_end(self, trainer: Trainer, row: dict[str, Any]) -> bool:
        """Called after each episode with its ``log.csv`` row; ``False`` stops the run."""
        return True

    def on_demo_progress(
        self, trainer: Trainer, phase: str, done: int, total: int, figures: dict[str, float]
    ) -> None:
        """Called while a run with demonstrations prepares, before its first episode.

        ``phase`` is ``"play"`` after each demonstration episode (``figures``:
        ``kept``, the successful ones so far) and ``"pretrain"`` after each
        pretraining update (``figures``: its ``demo_loss`` and ``demo_agreement``);
        ``done`` of ``total``.
        """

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

    def on_demo_progress(  # noqa: D102
        self, trainer: Trainer, phase: str, done: int, total: int, figures: dict[str, float]
    ) -> None:
        for cb in self.callbacks:
            cb.on_demo_progress(trainer, phase, done, total, figures)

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


#: The file of :class:`EvalCallback`'s ``keep_best`` in the run folder.
BEST_MODEL = "best.safetensors"
#: The metadata entry of :data:`BEST_MODEL` that holds its record (JSON).
BEST_RECORD_KEY = "best_record"
#: The snapshot an evaluation with ``rules`` loads its controller from (removed at once).
EVAL_SNAPSHOT = ".eval-rules.safetensors"
#: What a best record holds (:func:`read_best`).
_BEST_KEYS = ("episode", "success_rate", "eval_episodes", "eval_seed", "scenario")


def read_best(folder: str | os.PathLike[str]) -> dict[str, Any] | None:
    """The record of the run's ``best.safetensors`` (``keep_best``), or ``None`` if it has none.

    The record lives in the model file's own metadata (one file, written
    atomically, so weights and record always agree): ``episode``,
    ``success_rate``, ``mean_return``, ``total_steps``, and the evaluation that
    chose it, ``eval_episodes``, ``eval_seed`` and ``scenario``.

    Raises:
        CheckpointError: A ``best.safetensors`` without a valid record.
    """
    from lapctl.policies.dqn.checkpoint import load_model

    path = Path(folder) / BEST_MODEL
    if not path.exists():
        return None
    text = load_model(path).metadata.get(BEST_RECORD_KEY)
    try:
        best = json.loads(text) if text is not None else None
        if not isinstance(best, dict) or not all(k in best for k in _BEST_KEYS):
            raise ValueError(f"it needs {', '.join(_BEST_KEYS)}")
        rate = best["success_rate"]
        if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not 0 <= rate <= 1:
            raise ValueError(f"success_rate {rate!r} is no number in [0, 1]")
        for key in ("episode", "eval_episodes", "eval_seed"):
            if isinstance(best[key], bool) or not isinstance(best[key], int) or best[key] < 0:
                raise ValueError(f"{key} {best[key]!r} is no whole number >= 0")
    except ValueError as exc:
        raise CheckpointError(f"{path} carries no valid best record: {exc}") from exc
    return best


#: Columns of ``eval.csv`` (:class:`EvalCallback`), one row per evaluation.
EVAL_COLUMNS: tuple[str, ...] = (
    "episode",
    "total_steps",
    "episodes",
    "success_rate",
    "mean_return",
)


def _episode_of(line: str) -> float:
    """The episode of an ``eval.csv`` row (infinite for a row that does not parse)."""
    try:
        return int(line.split(",", 1)[0])
    except ValueError:
        return math.inf


class EvalCallback(Callback):
    """Evaluate the greedy online network every ``every`` episodes; append to ``eval.csv``.

    Each evaluation plays ``episodes`` greedy episodes with the seeds ``seed``,
    ``seed + 1``, ... in the run's scenario (a mix's scenarios in turn,
    :func:`~lapctl.policies.dqn.config.draw_scenario`: ``"mixed"`` A, B, C, A, ...), on
    envs of ``env_factory`` (default: the trainer's, so a ``randomize`` run's D
    episodes are randomised here too); training stops once the
    success rate reaches ``stop_at_success_rate`` (``None``: never).

    With ``keep_best``, the network of the best evaluation so far (the first
    of equal ones) is kept as ``best.safetensors`` in the run folder, its
    episode, success rate and evaluation in its metadata (:func:`read_best`). A
    resumed run goes on from that best unless it came after the checkpoint
    (that stretch is played again) or from other evaluation episodes (a
    :class:`~lapctl.errors.LapctlWarning`); a new run starts without one.
    Training seldom settles on its best stage (a DQN's greedy policy changes
    with small changes of its values), so this keeps the stage to evaluate on
    fresh seeds afterwards: these evaluation seeds chose it.

    With ``rules``, each evaluation plays the network as ``lapctl eval`` does:
    through :class:`~lapctl.policies.dqn.policy.DQNController` and its rules
    (blocked actions masked, loops avoided; in tracking the move head's hold,
    :class:`~lapctl.evaluation.controllers.DQNTrackPolicy`), loaded from a
    snapshot of the online network taken for it. Without, the plain greedy
    action of the online network (the rules can turn a failing greedy
    episode into a success, so the two rates differ).
    """

    def __init__(
        self,
        every: int = 100,
        episodes: int = 20,
        seed: int = 10**9,
        stop_at_success_rate: float | None = None,
        env_factory: Callable[[str], Any] | None = None,
        keep_best: bool = False,
        rules: bool = False,
    ) -> None:
        for name, flag in (("keep_best", keep_best), ("rules", rules)):
            if not isinstance(flag, bool):
                raise ConfigurationError(f"{name} must be True or False, got {flag!r}")
        self.keep_best = keep_best
        self.rules = rules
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
        #: ``keep_best``: the best evaluation so far (:func:`read_best`'s record), or ``None``.
        self.best: dict[str, Any] | None = None

    def on_training_start(self, trainer: Trainer) -> None:  # noqa: D102
        self._cut_eval_log(trainer)
        if not self.keep_best:
            return
        path = trainer.out_dir / BEST_MODEL
        # a new run's folder may hold an earlier run's best: not read, not kept
        best = None if trainer.episode == 0 else read_best(trainer.out_dir)
        if best is not None and best["episode"] > trainer.episode:  # that stretch is replayed
            best = None
        elif best is not None:
            mine = (self.episodes, self.seed, trainer.config.scenario, self.rules)
            theirs = (
                best["eval_episodes"],
                best["eval_seed"],
                best["scenario"],
                bool(best.get("rules", False)),  # (a record from before rules existed)
            )
            if mine != theirs:
                how = {True: "with the controller's rules", False: "greedy"}
                warnings.warn(
                    f"{path} was chosen on {theirs[0]} evaluation episodes from seed {theirs[1]} "
                    f"in {theirs[2]}, {how[theirs[3]]}; this run evaluates {mine[0]} from seed "
                    f"{mine[1]} in {mine[2]}, {how[mine[3]]}: the best starts afresh",
                    LapctlWarning,
                    stacklevel=2,
                )
                best = None
        if best is None:
            path.unlink(missing_ok=True)
        self.best = best

    def _cut_eval_log(self, trainer: Trainer) -> None:
        """``eval.csv`` as the run now stands: none for a new run, a resume's to its checkpoint."""
        path = trainer.out_dir / "eval.csv"
        if not path.exists():
            return
        if trainer.episode == 0:
            path.unlink()
            return
        lines = path.read_text().splitlines(keepends=True)
        kept = lines[:1] + [
            line
            for line in lines[1:]
            if _episode_of(line) <= trainer.episode and line.endswith("\n")
        ]
        if kept != lines:  # evaluated after the checkpoint (played again), or a torn last line
            atomic_write_text(path, "".join(kept))

    def evaluate(self, trainer: Trainer) -> tuple[float, float]:
        """Success rate and mean return of the online network now (greedy, or with ``rules``)."""
        from lapctl.evaluation.episode import check_policy_fits, policy_seed

        policy = self._controller(trainer) if self.rules else None
        successes, returns = 0, []
        for i in range(self.episodes):
            scenario = draw_scenario(trainer.config.scenario, i)
            if scenario not in self._envs:
                self._envs[scenario] = (self.env_factory or trainer.env_factory)(scenario)
            env = self._envs[scenario]
            if policy is not None:
                check_policy_fits(policy, env)
            obs, info = env.reset(seed=self.seed + i)
            if policy is not None:
                policy.reset(seed=policy_seed(self.seed + i))  # as run_episode seeds it
            total, terminated, truncated, reward = 0.0, False, False, 0.0
            while not (terminated or truncated):
                if policy is None:
                    action = int(np.argmax(trainer.agent.q_values(obs)))
                else:
                    action = policy.act(obs, info)
                obs, reward, terminated, truncated, info = env.step(action)
                total += float(reward)
            successes += int(episode_success(info, terminated, reward))
            returns.append(total)
        return successes / self.episodes, math.fsum(returns) / self.episodes

    @staticmethod
    def _controller(trainer: Trainer) -> Any:
        """The online network as ``lapctl eval`` plays it, loaded from a snapshot taken now."""
        from lapctl.evaluation.controllers import DQNTrackPolicy
        from lapctl.policies.dqn.policy import DQNController

        path = trainer.out_dir / EVAL_SNAPSHOT
        try:
            trainer.save_snapshot(path)
            dqn = DQNController(path)  # the rules' defaults, as make_policy("dqn") builds it
        finally:
            path.unlink(missing_ok=True)
        return DQNTrackPolicy(dqn) if trainer.config.task == "track" else dqn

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
            "episode": trainer.episode,
            "total_steps": trainer.total_steps,
            "success_rate": rate,
            "mean_return": round(mean_return, 6),
            "eval_episodes": self.episodes,
            "eval_seed": self.seed,
            "scenario": trainer.config.scenario,
            "rules": self.rules,
        }
        # the record in the model's own metadata: one file, written whole or not at all
        meta = {BEST_RECORD_KEY: json.dumps(best), "eval_success_rate": str(rate)}
        trainer.save_snapshot(trainer.out_dir / BEST_MODEL, meta)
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
