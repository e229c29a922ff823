"""The training loop of Algorithm 1: episodes, logs, checkpoints and resume (docs: *Training*).

Each episode's env seed and scenario derive from the run's seed and the episode
number alone (:func:`episode_seed`), so a resumed run meets the same episodes.
With ``demo_episodes`` the run first plays its demonstrations
(:mod:`lapctl.policies.dqn.demos`) and pretrains on them (``pretrain_updates``);
the checkpoint keeps them (``demos.npz``), so a resume goes on with the same ones.
With ``expert_label_weight`` the demonstrator also labels every frame of the
run's own episodes with the action it would take there (never taken).
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
import shlex
import time
import warnings
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch

from lapctl import _provenance
from lapctl._files import lock_folder
from lapctl._validation import check_seed
from lapctl.errors import CheckpointError, ConfigurationError, LapctlError
from lapctl.evaluation.episode import policy_seed
from lapctl.policies.dqn.agent import DQNAgent, resolve_device
from lapctl.policies.dqn.callbacks import Callback, CallbackList
from lapctl.policies.dqn.checkpoint import (
    _atomic_write,
    _read_bytes,
    check_resume_total,
    load_arrays,
    load_model,
    load_training_state,
    run_exists_error,
    save_arrays,
    save_model,
    save_training_state,
)
from lapctl.policies.dqn.config import DEMO_FLAGS, PRESETS, DQNConfig, draw_scenario
from lapctl.policies.dqn.curves import read_log_rows
from lapctl.policies.dqn.demos import (
    Demonstrations,
    DemonstratorFactory,
    make_demonstrator,
    play_demonstrations,
)
from lapctl.policies.dqn.labels import episode_success, feature_target, is_hard_start, move_label
from lapctl.policies.dqn.replay import ReplayBatch, ReplayBuffer
from lapctl.task import make_env

__all__ = [
    "Trainer",
    "TrainResult",
    "EnvFactory",
    "LOG_COLUMNS",
    "DEMO_LOG_COLUMNS",
    "EXPERT_LOG_COLUMNS",
    "episode_seed",
    "read_log",
]

#: Builds the env of one scenario (``"A"``, ``"B"``, ``"C"`` or ``"D"``).
EnvFactory = Callable[[str], Any]

#: Columns of a run's ``log.csv``, one row per episode.
LOG_COLUMNS: tuple[str, ...] = (
    "episode",
    "scenario",
    "steps",
    "total_steps",
    "return",
    "success",
    "success_rate_100",
    "mean_return_100",
    "loss",
    "mean_q",
    "move_accuracy",
    "epsilon",
    "steps_per_s",
    "wall_s",
)
#: Columns a run with demonstrations adds after :data:`LOG_COLUMNS`: the episode's mean
#: large-margin loss and greedy agreement with the demonstrator on the demonstrations
#: of its updates (NaN without any).
DEMO_LOG_COLUMNS: tuple[str, ...] = ("demo_loss", "demo_agreement")
#: Columns a run with expert labels (``expert_label_weight``) adds after those: the
#: episode's mean large-margin loss and greedy agreement with the labels on the labelled
#: agent transitions of its updates (NaN without any).
EXPERT_LOG_COLUMNS: tuple[str, ...] = ("expert_loss", "expert_agreement")
#: The file of a run's demonstrations (written with its first checkpoint).
_DEMO_FILE = "demos.npz"
#: Pretraining updates whose figures the run's record averages (the last ones).
_PRETRAIN_FIGURES = 100


@dataclass(frozen=True)
class TrainResult:
    """A finished (or extended) run: totals, this call's ``wall_s``, the last 100 episodes.

    ``checkpoint_path`` is ``None`` without a ``CheckpointCallback``.
    """

    out_dir: Path
    episodes: int
    total_steps: int
    updates: int
    wall_s: float
    success_rate_100: float
    mean_return_100: float
    model_path: Path
    checkpoint_path: Path | None


#: The settings a resume may change, and their ``lapctl train`` flags.
_RESUME_FLAGS = {
    "scenario": "--scenario",
    "failed_start_replay": "--failed-start-replay",
    "learning_rate": "--learning-rate",
    "epsilon_end": "--epsilon-end",
}
#: Failed starts kept for ``DQNConfig.failed_start_replay``.
_MAX_FAILED_STARTS = 512
#: Resets tried for one hard start (``DQNConfig.hard_start_fraction``).
_HARD_START_TRIES = 400


def episode_seed(seed: int, episode: int) -> tuple[int, int]:
    """Env reset seed and scenario draw of ``episode``, from the run's ``seed`` only.

    >>> episode_seed(0, 5) == episode_seed(0, 5), episode_seed(0, 5) != episode_seed(0, 6)
    (True, True)
    """
    rng = np.random.default_rng([int(seed), int(episode), 0x1A9C])
    env_seed, draw = rng.integers(0, 2**31 - 1, size=2)
    return int(env_seed), int(draw)


def _pair_options(config: DQNConfig) -> dict[str, Any]:
    """The env's ``instruments`` and ``focus`` of a pair config (none for one instrument).

    One instrument passes neither, so its env is made exactly as before they existed.
    """
    if config.instruments == 1:
        return {}
    return {"instruments": config.instruments, "focus": config.focus}


def _appearance_options(config: DQNConfig, scenario: str) -> dict[str, Any]:
    """``randomize=True`` for a D env of a ``randomize`` config; nothing for any other env.

    A, B and C have no randomisation, and a config without it passes nothing, so
    those envs are made exactly as before the option existed.
    """
    return {"randomize": True} if config.randomize and scenario == "D" else {}


class Trainer:
    """Trains a :class:`DQNAgent` on the lapctl env, with logs and checkpoints.

    Args:
        config: Hyperparameters and task.
        out_dir: Run folder (created); one that holds a run is refused (see :meth:`resume`).
        seed: The one seed of torch, numpy and every episode's env.
        device: ``"cpu"`` or ``"cuda"``.
        env_factory: ``scenario -> env``; defaults to :func:`lapctl.task.make_env` with the
            config's task, image size, ``max_steps``, ``arm``, ``scope_angle_deg``, ``roll``,
            with two instruments ``instruments`` and ``focus``, and in scenario D
            ``randomize`` when the config randomises.
        init_from: A model (or checkpoint) whose weights both networks start from;
            its path and SHA-256 are recorded.
        git_commit: The commit to record (``None``: HEAD now).
        demonstrator: ``(scenario, env) -> policy`` playing the demonstrations of a
            config with ``demo_episodes`` and labelling the run's own frames of one with
            ``expert_label_weight``; defaults to the ground-truth discrete IBVS
            (:func:`~lapctl.policies.dqn.demos.make_demonstrator`).

    ``out_dir`` is locked (:func:`lapctl._files.lock_folder`) from before
    ``config.json`` is written until :meth:`train` returns or :meth:`close`.

    Raises:
        ConfigurationError: A bad seed or device; an ``out_dir`` that holds a run,
            cannot be written, or is locked.
        CheckpointError: An unreadable ``init_from``, or one of another architecture.
    """

    def __init__(
        self,
        config: DQNConfig,
        out_dir: str | os.PathLike[str],
        seed: int = 0,
        device: str = "cpu",
        env_factory: EnvFactory | None = None,
        _resuming: bool = False,
        init_from: str | os.PathLike[str] | None = None,
        git_commit: str | None = None,
        _lock: int | None = None,
        demonstrator: DemonstratorFactory | None = None,
    ) -> None:
        self._lock = -1 if _lock is None else _lock  # the folder's lock, once held
        self.demonstrator: DemonstratorFactory = demonstrator or (
            lambda scenario, env: make_demonstrator(config, env)
        )
        self._log: Any = None  # the open log.csv while train() runs
        self.config = config
        self.seed = cast(int, check_seed(seed, "seed", allow_none=False))
        self.out_dir = Path(out_dir)
        self.env_factory: EnvFactory = env_factory or (
            lambda scenario: make_env(
                config.task,
                scenario,
                "discrete",
                config.image_size,
                max_steps=config.max_steps,
                arm=config.arm,
                scope_angle_deg=config.scope_angle_deg,
                roll=config.roll,
                **_pair_options(config),
                **_appearance_options(config, scenario),
            )
        )
        self._envs: dict[str, Any] = {}
        self._labellers: dict[str, Any] = {}  # the demonstrators of expert_label_weight
        try:
            self._init(config, device, _resuming, init_from, git_commit)
        except BaseException:
            self.close()
            raise

    def _init(
        self,
        config: DQNConfig,
        device: str,
        _resuming: bool,
        init_from: str | os.PathLike[str] | None,
        git_commit: str | None,
    ) -> None:
        # check the device and read (and check) the initial weights before anything is written
        resolve_device(device)
        initial = None if init_from is None else self._read_initial_weights(init_from)
        if not _resuming and (self.out_dir / "checkpoint.pt").exists():
            raise run_exists_error(self.out_dir)
        try:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            (self.out_dir / ".write-probe").write_bytes(b"")
            (self.out_dir / ".write-probe").unlink()
        except OSError as exc:
            raise ConfigurationError(f"cannot write to --out {self.out_dir}: {exc}") from exc
        if self._lock < 0:
            self._lock = lock_folder(self.out_dir)  # before anything of the run is written
        if not _resuming:
            if (self.out_dir / "checkpoint.pt").exists():  # written before the lock was held
                raise run_exists_error(self.out_dir)
            # a run stopped before its first checkpoint left only a log: nothing to resume,
            # so it starts over (the stale log would otherwise be appended to)
            (self.out_dir / "log.csv").unlink(missing_ok=True)
        if config.num_threads is not None:
            torch.set_num_threads(config.num_threads)
        torch.manual_seed(self.seed)
        self.rng = np.random.default_rng([self.seed, 0x5EED])
        self.agent = DQNAgent(config, device=device)
        shape = (config.image_size, config.image_size, 3)
        self.buffer = ReplayBuffer(config.replay_capacity, shape)
        self.episode = 0
        self.total_steps = 0
        self.recent_returns: deque[float] = deque(maxlen=100)
        self.recent_successes: deque[bool] = deque(maxlen=100)
        #: ``(env seed, scenario draw)`` of failed starts (``failed_start_replay``).
        self.failed_starts: deque[tuple[int, int]] = deque(maxlen=_MAX_FAILED_STARTS)
        self.replayed_starts = 0
        #: The commit of the code that runs this call (HEAD can move while a run trains).
        self.git_commit = git_commit if git_commit is not None else _provenance.git_commit()
        #: Every call's ``{"at_episode", "git_commit"}`` (a resume adds one when it differs).
        self.code_commits: list[dict[str, Any]] = [{"at_episode": 0, "git_commit": self.git_commit}]
        #: Episodes that began at a hard start (``hard_start_fraction``).
        self.hard_starts = 0
        #: ``{"path", "sha256"}`` of the model the run's weights started from, if any.
        self.init_from: dict[str, str] | None = None
        #: ``{"at_episode": E, "changes": {field: [old, new]}}`` per resume that changed settings.
        self.resume_changes: list[dict[str, Any]] = []
        self._replay_file: str | None = None
        #: The demonstrations (``demo_episodes``), once played or restored.
        self.demos: Demonstrations | None = None
        #: What the run's demonstrations and pretraining gave (the checkpoint and card keep it).
        self.demo_record: dict[str, Any] = {}
        self._demos_saved = False  # demos.npz written by this trainer
        if initial is not None:
            network, self.init_from = initial
            self.agent.online.load_state_dict(network.state_dict())
            self.agent.sync_target()
        if not _resuming:
            run: dict[str, Any] = {"config": config.to_dict(), "seed": self.seed}
            if self.init_from:
                run["init_from"] = self.init_from
            _write(self.out_dir / "config.json", json.dumps(run, indent=2, sort_keys=True))

    def _read_initial_weights(
        self, path: str | os.PathLike[str]
    ) -> tuple[torch.nn.Module, dict[str, str]]:
        net = load_model(path).network
        if net.n_actions != self.config.n_actions or net.image_size != self.config.image_size:
            raise CheckpointError(
                f"{path} is of another architecture: {net.n_actions} actions on "
                f"{net.image_size}x{net.image_size} frames, this run has "
                f"{self.config.n_actions} on {self.config.image_size}x{self.config.image_size}"
                f" (task {self.config.task!r})"
            )
        return net, {"path": str(path), "sha256": hashlib.sha256(_read_bytes(path)).hexdigest()}

    @classmethod
    def resume(
        cls,
        out_dir: str | os.PathLike[str],
        episodes: int | None = None,
        device: str = "cpu",
        env_factory: EnvFactory | None = None,
        failed_start_replay: float | None = None,
        scenario: str | None = None,
        learning_rate: float | None = None,
        epsilon_end: float | None = None,
        git_commit: str | None = None,
        demonstrator: DemonstratorFactory | None = None,
    ) -> Trainer:
        """Reload the run in ``out_dir`` from its last checkpoint (the folder locked first).

        ``episodes`` is a new total (``None`` keeps it); ``failed_start_replay``,
        ``scenario``, ``learning_rate`` and ``epsilon_end`` change those fields from
        here on (``None`` keeps them). Log rows after the checkpoint are dropped, as
        is a torn last line (with a :class:`~lapctl.errors.LapctlWarning`).
        ``demonstrator`` is the run's own, as given to the constructor: the
        demonstrations are reloaded, but a run with ``expert_label_weight`` asks it
        again for every state (``None``: the default demonstrator).

        Raises:
            CheckpointError: No readable checkpoint, or a log damaged before its
                last line or short of the checkpoint.
            ConfigurationError: An invalid new value; a locked ``out_dir``.
        """
        out = Path(out_dir)
        lock = lock_folder(out) if out.is_dir() else -1  # (no folder: the checkpoint's error)
        try:
            state = load_training_state(out / "checkpoint.pt")
            try:
                config = DQNConfig.from_json(state["config"])
                seed = int(state["seed"])
            except (KeyError, TypeError, ValueError, ConfigurationError) as exc:
                raise CheckpointError(f"checkpoint in {out} has no valid config: {exc}") from exc
            check_resume_total(state, episodes, out)  # before the log or replay is touched
            if episodes is not None:
                config = config.with_overrides(episodes=episodes)
            changes: dict[str, list[Any]] = {}
            for field, value in zip(
                _RESUME_FLAGS,
                (scenario, failed_start_replay, learning_rate, epsilon_end),
                strict=True,
            ):
                if value is not None and value != getattr(config, field):
                    changes[field] = [getattr(config, field), value]
                    config = config.with_overrides(**{field: value})
        except BaseException:
            if lock >= 0:
                os.close(lock)
            raise
        trainer = cls(
            config,
            out,
            seed,
            device,
            env_factory,
            _resuming=True,
            git_commit=git_commit,
            _lock=lock,
            demonstrator=demonstrator,
        )
        try:
            trainer._restore(state)
        except BaseException:
            trainer.close()
            raise
        if changes and trainer.episode > 0:  # at episode 0 the run simply starts so
            trainer.resume_changes.append({"at_episode": trainer.episode, "changes": changes})
        return trainer

    def _restore(self, state: dict[str, Any]) -> None:
        try:
            self.agent.load_state_dict(state["agent"])
            counters = state["counters"]
            self.episode = int(counters["episode"])
            self.total_steps = int(counters["total_steps"])
            self.recent_returns.extend(float(v) for v in state["recent_returns"])
            self.recent_successes.extend(bool(v) for v in state["recent_successes"])
            self.rng.bit_generator.state = json.loads(state["numpy_rng"])
            torch.set_rng_state(state["torch_rng"])
            replay_file = state.get("replay_file")
            self.failed_starts.extend((int(a), int(b)) for a, b in state.get("failed_starts", []))
            self.replayed_starts = int(state.get("replayed_starts", 0))
            self.hard_starts = int(state.get("hard_starts", 0))
            init_from = state.get("init_from")
            self.init_from = json.loads(init_from) if init_from else None
            self.resume_changes = list(json.loads(state.get("resume_changes", "[]")))
            # a checkpoint from before the list was kept knows no earlier commit
            commits = json.loads(state.get("code_commits", "[]"))
            if not isinstance(commits, list) or not all(isinstance(c, dict) for c in commits):
                raise ValueError(f"code_commits is not a list of records: {commits!r:.80}")
            if not commits or commits[-1].get("git_commit") != self.git_commit:
                commits.append({"at_episode": self.episode, "git_commit": self.git_commit})
            self.code_commits = commits
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            raise CheckpointError(f"checkpoint in {self.out_dir} is incomplete: {exc}") from exc
        if replay_file:
            self.buffer.load_state_dict(load_arrays(self.out_dir / str(replay_file)))
            self._replay_file = str(replay_file)
        if self.config.demo_episodes > 0:
            self._restore_demos(state)
        self._truncate_log(self.episode)

    def _restore_demos(self, state: dict[str, Any]) -> None:
        """Reload the demonstrations the checkpoint names (a run with them always has them)."""
        try:
            record = json.loads(state.get("demos") or "{}")
            arrays = load_arrays(self.out_dir / str(record["file"])) if record else None
            if arrays is None:
                raise KeyError("demos")
            capacity = int(np.asarray(arrays["meta"])[0])
            buffer = ReplayBuffer(capacity, tuple(int(v) for v in arrays["frame_shape"]))
            played, kept = int(record["played"]), int(record["kept"])
            if buffer.frame_shape != self.buffer.frame_shape:
                raise ValueError(
                    f"its frames are {buffer.frame_shape}, the run's {self.buffer.frame_shape}"
                )
        except (KeyError, IndexError, TypeError, ValueError, LapctlError) as exc:
            raise CheckpointError(
                f"checkpoint in {self.out_dir} has no readable demonstrations, which its "
                f"config (demo_episodes={self.config.demo_episodes}) needs: {exc}"
            ) from exc
        buffer.load_state_dict(arrays)
        if len(buffer) != record.get("transitions"):
            raise CheckpointError(
                f"the demonstrations in {self.out_dir} hold {len(buffer)} transitions, the "
                f"checkpoint names {record.get('transitions')!r}: they are another run's"
            )
        self.demos = Demonstrations(buffer, played, kept)
        self.demo_record = record
        self._demos_saved = True

    def _truncate_log(self, episodes: int) -> None:
        """Keep the log's rows of episodes 1 to ``episodes`` (the checkpoint's), no other."""
        path = self.out_dir / "log.csv"
        if not path.exists():
            return
        rows = read_log_rows(path, CheckpointError)
        if len(rows) < episodes:
            raise CheckpointError(
                f"{path} logs {len(rows)} episodes, the checkpoint in {self.out_dir} is at "
                f"episode {episodes}: the log lost rows of episodes the checkpoint counts"
            )
        del rows[episodes:]  # logged after the checkpoint: they are played again
        text = io.StringIO()
        writer = csv.DictWriter(text, fieldnames=self.log_columns, lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
        _write(path, text.getvalue())

    def train(
        self,
        max_total_steps: int | None = None,
        callbacks: Callback | Sequence[Callback] | None = None,
    ) -> TrainResult:
        """Run episodes until ``config.episodes`` are done, then save the model.

        ``max_total_steps`` also stops after the episode that reaches that many
        env steps; ``callbacks`` (:mod:`lapctl.policies.dqn.callbacks`) need a
        ``CheckpointCallback`` for the run to be resumable. The folder's lock is
        released on return.
        """
        callback = CallbackList(
            [callbacks] if isinstance(callbacks, Callback) else list(callbacks or [])
        )
        if self._lock < 0:  # a second call, after the first released the folder
            self._lock = lock_folder(self.out_dir)
        try:
            return self._train(max_total_steps, callback)
        finally:
            self.close()  # the run's files are written: the folder is free again

    def _train(self, max_total_steps: int | None, callback: CallbackList) -> TrainResult:
        cfg = self.config
        t0 = time.perf_counter()
        log_path = self.out_dir / "log.csv"
        new_log = not log_path.exists()
        callback.on_training_start(self)
        try:
            with log_path.open("a", newline="") as fh:
                self._log = fh
                log = csv.DictWriter(fh, fieldnames=self.log_columns, lineterminator="\n")
                if new_log:
                    log.writeheader()
                if cfg.demo_episodes > 0 and self.demos is None:
                    self._learn_demonstrations(callback)
                while self.episode < cfg.episodes and (
                    max_total_steps is None or self.total_steps < max_total_steps
                ):
                    row = self._run_episode(t0)
                    log.writerow(row)
                    fh.flush()
                    if not callback.on_episode_end(self, row):
                        break
                callback.on_training_end(self)
        finally:
            self._log = None
            for env in self._envs.values():
                env.close()
            self._envs.clear()
            self._labellers.clear()  # each was built on its env
        model_path = self.save_final_model(time.perf_counter() - t0)
        checkpoint = self.out_dir / "checkpoint.pt"
        return TrainResult(
            out_dir=self.out_dir,
            episodes=self.episode,
            total_steps=self.total_steps,
            updates=self.agent.updates,
            wall_s=time.perf_counter() - t0,
            success_rate_100=self._success_rate(),
            mean_return_100=self._mean_return(),
            model_path=model_path,
            checkpoint_path=checkpoint if checkpoint.is_file() else None,
        )

    @property
    def log_columns(self) -> tuple[str, ...]:
        """This run's ``log.csv`` columns: :data:`LOG_COLUMNS`, then those of its options.

        With demos :data:`DEMO_LOG_COLUMNS`, then with expert labels
        :data:`EXPERT_LOG_COLUMNS`.
        """
        cfg = self.config
        return (
            LOG_COLUMNS
            + (DEMO_LOG_COLUMNS if cfg.demo_episodes > 0 else ())
            + (EXPERT_LOG_COLUMNS if cfg.expert_label_weight > 0 else ())
        )

    def _expert_label(self, labeller: Any, obs: Any, info: Any) -> int:
        """The demonstrator's action in the state of ``obs`` (not taken), or -1 without labels."""
        if labeller is None:
            return -1
        action = labeller.act(obs, info)
        n = self.config.n_actions
        if (
            isinstance(action, bool)
            or not isinstance(action, (int, np.integer))
            or not (0 <= action < n)
        ):
            raise ConfigurationError(
                f"the demonstrator labelled a state with {action!r}, not one of the run's "
                f"{n} discrete actions (0 to {n - 1})"
            )
        return int(action)

    def _env(self, scenario: str) -> Any:
        """The run's env of ``scenario`` (made on first use, closed when :meth:`train` ends)."""
        if scenario not in self._envs:
            self._envs[scenario] = self.env_factory(scenario)
        return self._envs[scenario]

    def _learn_demonstrations(self, callback: CallbackList) -> None:
        """Play the demonstrations, then pretrain on them alone (``pretrain_updates``)."""
        cfg = self.config
        self.demos = play_demonstrations(
            cfg,
            self.seed,
            self._env,
            self.demonstrator,
            self.buffer.frame_shape,
            on_episode=lambda done, kept: callback.on_demo_progress(
                self, "play", done, cfg.demo_episodes, {"kept": kept}
            ),
        )
        buffer = self.demos.buffer
        losses: deque[float] = deque(maxlen=_PRETRAIN_FIGURES)
        agreements: deque[float] = deque(maxlen=_PRETRAIN_FIGURES)
        for done in range(1, cfg.pretrain_updates + 1):
            batch = buffer.sample(cfg.batch_size, self.rng, cfg.n_step, cfg.gamma)
            stats = self.agent.update(batch, n_demo=cfg.batch_size)
            losses.append(stats.demo_loss)
            agreements.append(stats.demo_agreement)
            figures = {"demo_loss": stats.demo_loss, "demo_agreement": stats.demo_agreement}
            callback.on_demo_progress(self, "pretrain", done, cfg.pretrain_updates, figures)
        self.demo_record = {
            "file": _DEMO_FILE,
            "played": self.demos.played,
            "kept": self.demos.kept,
            "transitions": len(buffer),
            "pretrain_updates": cfg.pretrain_updates,
        }
        if losses:  # the last updates' means
            self.demo_record["pretrain_demo_loss"] = float(np.mean(losses))
            self.demo_record["pretrain_demo_agreement"] = float(np.mean(agreements))

    def _sample(self) -> tuple[ReplayBatch, int]:
        """An update's batch and how many of its transitions (the first) are demonstrations.

        Without demonstrations in the batch (none, or ``demo_fraction`` 0) it is the
        replay's sample alone, drawn as it always was.
        """
        cfg = self.config
        n_demo = cfg.demo_batch_size
        if self.demos is None or n_demo == 0:
            return self.buffer.sample(cfg.batch_size, self.rng, cfg.n_step, cfg.gamma), 0
        demo = self.demos.buffer.sample(n_demo, self.rng, cfg.n_step, cfg.gamma)
        if n_demo == cfg.batch_size:
            return demo, n_demo
        own = self.buffer.sample(cfg.batch_size - n_demo, self.rng, cfg.n_step, cfg.gamma)
        return ReplayBatch.join(demo, own), n_demo

    def close(self) -> None:
        """Release the run folder's lock (:meth:`train` does when it returns); idempotent."""
        if self._lock >= 0:
            os.close(self._lock)
            self._lock = -1

    def __del__(self) -> None:
        self.close()

    def _success_rate(self) -> float:
        return float(np.mean(self.recent_successes)) if self.recent_successes else 0.0

    def _mean_return(self) -> float:
        return float(np.mean(self.recent_returns)) if self.recent_returns else 0.0

    def _hard_start(self, env: Any) -> tuple[int, np.ndarray, dict[str, Any]]:
        """Reset ``env`` from this episode's own seed stream until the start is hard (or warn)."""
        rng = np.random.default_rng([self.seed, self.episode, 0x4A2D])
        for _ in range(_HARD_START_TRIES):
            env_seed = int(rng.integers(0, 2**31 - 1))
            obs, info = env.reset(seed=env_seed)
            if is_hard_start(info):
                self.hard_starts += 1
                break
        else:
            warnings.warn(
                f"episode {self.episode + 1}: no hard start in {_HARD_START_TRIES} resets; "
                "it starts from the last (uniform) one",
                RuntimeWarning,
                stacklevel=2,
            )
        return env_seed, obs, info

    def _run_episode(self, t0: float) -> dict[str, Any]:
        cfg = self.config
        env_seed, draw = episode_seed(self.seed, self.episode)
        p_replay = cfg.failed_start_replay
        replayed = False
        if p_replay > 0 and self.failed_starts and self.rng.random() < p_replay:
            env_seed, draw = self.failed_starts.popleft()
            self.replayed_starts += 1
            replayed = True
        scenario = draw_scenario(cfg.scenario, draw)
        env = self._env(scenario)
        t_start = time.perf_counter()
        # drawn before the reset (each reset reseeds the env) to save a replaced uniform reset
        if cfg.hard_start_fraction > 0 and self.rng.random() < cfg.hard_start_fraction:
            if replayed:  # the hard start wins; the replayed start was not played
                self.replayed_starts -= 1
            env_seed, obs, info = self._hard_start(env)
        else:
            obs, info = env.reset(seed=env_seed)
        labeller = None
        if cfg.expert_label_weight > 0:  # the demonstrator labels each state; the agent acts
            if scenario not in self._labellers:
                self._labellers[scenario] = self.demonstrator(scenario, env)
            labeller = self._labellers[scenario]
            labeller.reset(seed=policy_seed(env_seed))  # as a demonstration's (demos._play)
        self.buffer.start_episode(
            obs, move_label(info), feature_target(info), self._expert_label(labeller, obs, info)
        )
        ep_return, steps = 0.0, 0
        losses: list[float] = []
        qs: list[float] = []
        accs: list[float] = []
        demo_losses: list[float] = []
        demo_agreements: list[float] = []
        expert_figures: list[tuple[float, float]] = []
        terminated = truncated = False
        reward = 0.0
        eps = cfg.epsilon(self.total_steps)
        while not (terminated or truncated):
            eps = cfg.epsilon(self.total_steps)
            if cfg.random_warmup and self.total_steps < cfg.learning_starts:
                eps = 1.0
            action = self.agent.act(obs, eps, self.rng)
            obs, reward, terminated, truncated, info = env.step(action)
            reward = float(reward)
            self.buffer.add(
                action,
                reward,
                obs,
                terminated,
                truncated,
                move_label(info),
                feature_target(info),
                # an episode's last frame starts no transition: it needs no label
                -1 if terminated or truncated else self._expert_label(labeller, obs, info),
            )
            ep_return += reward
            steps += 1
            self.total_steps += 1
            if (
                self.total_steps >= cfg.learning_starts
                and self.total_steps % cfg.train_every == 0
                and len(self.buffer) >= cfg.batch_size
            ):
                batch, n_demo = self._sample()
                stats = self.agent.update(batch, n_demo=n_demo)
                demo_losses.append(stats.demo_loss)
                demo_agreements.append(stats.demo_agreement)
                expert_figures.append((stats.expert_loss, stats.expert_agreement))
                losses.append(stats.td_loss)
                qs.append(stats.mean_q)
                accs.append(stats.move_accuracy)
        success = episode_success(info, terminated, reward)
        if not success and p_replay > 0:
            self.failed_starts.append((env_seed, draw))
        self.episode += 1
        self.recent_returns.append(ep_return)
        self.recent_successes.append(success)
        dt = time.perf_counter() - t_start
        row = {
            "episode": self.episode,
            "scenario": scenario,
            "steps": steps,
            "total_steps": self.total_steps,
            "return": round(ep_return, 6),
            "success": int(success),
            "success_rate_100": self._success_rate(),
            "mean_return_100": round(self._mean_return(), 6),
            "loss": float(np.mean(losses)) if losses else math.nan,
            "mean_q": float(np.mean(qs)) if qs else math.nan,
            "move_accuracy": float(np.mean(accs)) if accs else math.nan,
            "epsilon": round(eps, 6),
            "steps_per_s": round(steps / dt, 3) if dt > 0 else math.nan,
            "wall_s": round(time.perf_counter() - t0, 3),
        }
        if cfg.demo_episodes > 0:
            row["demo_loss"] = float(np.mean(demo_losses)) if demo_losses else math.nan
            row["demo_agreement"] = float(np.mean(demo_agreements)) if demo_agreements else math.nan
        if cfg.expert_label_weight > 0:
            means = np.mean(expert_figures, axis=0) if expert_figures else (math.nan, math.nan)
            row["expert_loss"], row["expert_agreement"] = float(means[0]), float(means[1])
        return row

    def save_checkpoint(self, replay: bool = True) -> Path:
        """Write the checkpoint (and the replay file), atomically, after syncing the log."""
        if self._log is not None:
            self._log.flush()
            os.fsync(self._log.fileno())
        replay_file = None
        if replay:
            replay_file = f"replay-{self.buffer.frames_written}.npz"
            if replay_file != self._replay_file:
                save_arrays(self.out_dir / replay_file, self.buffer.state_dict())
        if self.demos is not None and not self._demos_saved:  # written once: they never change
            save_arrays(self.out_dir / _DEMO_FILE, self.demos.buffer.state_dict())
        state = {
            "config": self.config.to_json(),
            "seed": self.seed,
            "agent": self.agent.state_dict(),
            "counters": {"episode": self.episode, "total_steps": self.total_steps},
            "recent_returns": [float(v) for v in self.recent_returns],
            "recent_successes": [bool(v) for v in self.recent_successes],
            "numpy_rng": json.dumps(self.rng.bit_generator.state),
            "torch_rng": torch.get_rng_state(),
            "replay_file": replay_file or "",
            "failed_starts": [[int(a), int(b)] for a, b in self.failed_starts],
            "replayed_starts": int(self.replayed_starts),
            "hard_starts": int(self.hard_starts),
            "init_from": json.dumps(self.init_from) if self.init_from else "",
            "resume_changes": json.dumps(self.resume_changes),
            "code_commits": json.dumps(self.code_commits),
        }
        if self.demos is not None:
            state["demos"] = json.dumps(self.demo_record)
        path = save_training_state(self.out_dir / "checkpoint.pt", state)
        self._replay_file = replay_file
        self._demos_saved = self.demos is not None
        for stale in self.out_dir.glob("replay-*.npz"):  # older ones, now unreferenced
            if stale.name != replay_file:
                stale.unlink(missing_ok=True)
        return path

    def save_snapshot(self, path: Path | None = None, meta: dict[str, str] | None = None) -> Path:
        """Save the online network now (atomically), by default as ``snapshots/ep<episode>.safetensors``.

        ``meta`` adds entries to the model's metadata (the episode, steps and
        updates are always there).
        """
        meta = {
            "seed": str(self.seed),
            "episodes": str(self.episode),
            "total_steps": str(self.total_steps),
            "updates": str(self.agent.updates),
            **(meta or {}),
        }
        if path is None:
            path = self.out_dir / "snapshots" / f"ep{self.episode}.safetensors"
        return save_model(path, self.agent.online, self.config, meta)

    def save_final_model(self, wall_s: float) -> Path:
        """Save the online network as ``model.safetensors`` with its ``model.json`` card."""
        commit = self.git_commit
        meta = {"seed": str(self.seed), "episodes": str(self.episode)}
        if commit:
            meta["git_commit"] = commit
        path = save_model(self.out_dir / "model.safetensors", self.agent.online, self.config, meta)
        card = {
            "model": path.name,
            "preset": self.config.preset,
            "task": self.config.task,
            "scenario": self.config.scenario,
            "seed": self.seed,
            "episodes": self.episode,
            "total_steps": self.total_steps,
            "updates": self.agent.updates,
            "hard_starts": self.hard_starts,
            "success_rate_last_100": self._success_rate(),
            "mean_return_last_100": self._mean_return(),
            "wall_s_last_call": round(wall_s, 3),
            "machine": {
                **_provenance.machine_info(),
                "torch_threads": torch.get_num_threads(),
                "device": str(self.agent.device),
                "torch": torch.__version__,
            },
            "git_commit": commit,
            "git_commits": self.code_commits,
            "parameters": self.agent.online.parameter_count(),
            "config": self.config.to_dict(),
            "command": self._command(),
        }
        if self.init_from:
            card["init_from"] = self.init_from
        if self.demo_record:
            card["demonstrations"] = {k: v for k, v in self.demo_record.items() if k != "file"}
        _write(self.out_dir / "model.json", json.dumps(card, indent=2, sort_keys=True))
        return path

    def _command(self) -> str:
        """The ``lapctl train`` lines that rebuild this run: its start, then one per resume change."""
        start = self.config
        for change in reversed(self.resume_changes):
            start = start.with_overrides(**{f: old for f, (old, _) in change["changes"].items()})
        ends = [int(c["at_episode"]) for c in self.resume_changes] + [self.config.episodes]
        lines = [self._start_command(start.with_overrides(episodes=ends[0]))]
        for change, end in zip(self.resume_changes, ends[1:], strict=True):
            words = ["lapctl", "train", "--resume", "--out", str(self.out_dir)]
            words += ["--episodes", str(end)]
            for field, (_, new) in change["changes"].items():
                words += [_RESUME_FLAGS[field], str(new)]
            lines.append(shlex.join(words))
        return "; then ".join(lines)

    def _start_command(self, cfg: DQNConfig) -> str:
        """The line that starts a run with ``cfg`` (fields off the preset as flags or ``--set``)."""
        words = ["lapctl", "train", "--preset", cfg.preset, "--episodes", str(cfg.episodes)]
        words += ["--seed", str(self.seed), "--scenario", cfg.scenario, "--task", cfg.task]
        base = PRESETS.get(cfg.preset)
        if base is not None:
            flags = {
                "max_steps": "--max-steps",
                "failed_start_replay": "--failed-start-replay",
                "hard_start_fraction": "--hard-starts",
                "precision": "--precision",
                "num_threads": "--threads",
                "instruments": "--instruments",
                "focus": "--focus",
                "augment_shift": "--augment-shift",
                **DEMO_FLAGS,
            }
            skip = {"preset", "episodes", "scenario", "task"}
            for field, value in cfg.to_dict().items():
                if field in skip or value == getattr(base, field):
                    continue
                if field == "randomize" and value is True:
                    words.append("--randomize")
                elif field in flags and value is not None:
                    words += [flags[field], str(value)]
                else:
                    words += ["--set", f"{field}={json.dumps(value)}"]
        if self.init_from:
            words += ["--init-from", self.init_from["path"]]
        words += ["--out", str(self.out_dir)]
        return shlex.join(words)


def _write(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` whole or not at all (CheckpointError when it cannot)."""
    _atomic_write(path, lambda fh: fh.write(text.encode()))


def read_log(path: str | os.PathLike[str]) -> list[dict[str, str]]:
    """Rows of a ``log.csv`` as dictionaries of strings."""
    with Path(path).open(newline="") as fh:
        return list(csv.DictReader(fh))
