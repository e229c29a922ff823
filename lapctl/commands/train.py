"""``lapctl train``: train the DQN, log, checkpoint, and continue an interrupted run.

``--seed S`` trains one run in ``--out``; ``--seeds 1,2,3`` one run per seed
in ``--out/seed_<s>/`` (:mod:`lapctl.policies.dqn.multiseed`). Checkpoints,
snapshots, evaluation, TensorBoard and the progress bar
(:class:`ProgressCallback`, this layer's own) are callbacks built from the
flags. The run folder (with ``--seeds``, the parent and every seed folder) is
locked while the run writes it, so a second run or a resume into it exits with
status 2 and changes nothing. torch is imported only when the command runs.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
from pathlib import Path
from typing import Any

from lapctl._validation import check_seed
from lapctl.errors import ConfigurationError
from lapctl.policies.dqn.callbacks import Callback
from lapctl.policies.dqn.config import PRESETS, SCENARIOS, TASKS

__all__ = ["add_parser", "run", "ProgressCallback", "MAX_EPISODES"]

#: The most training episodes of one run (``--episodes``, ``--set episodes=``):
#: 100 times the longest run recorded (the shipped models' 9500 and fewer).
MAX_EPISODES = 1_000_000


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``train`` sub-command to ``subparsers``."""
    p = subparsers.add_parser(
        "train",
        help="train the DQN controller",
        description="Train the DQN of Yu et al. (2022) on the lapctl env (Algorithm 1).",
    )
    p.add_argument(
        "--preset",
        choices=tuple(PRESETS),
        default="improved",
        help="hyperparameters: the paper's exactly, or the improved set (default)",
    )
    p.add_argument(
        "--episodes",
        type=int,
        help=f"training episodes, at most {MAX_EPISODES} (default: the preset's); with --resume, "
        "the new total",
    )
    p.add_argument("--seed", type=int, help="the run's one seed (default 0); not with --seeds")
    p.add_argument(
        "--seeds",
        metavar="LIST",
        help="train one run per seed in --out/seed_<s>/, in parallel: 1,2,3 or 1-3",
    )
    p.add_argument(
        "--backend",
        choices=("local", "ray"),
        help="with --seeds: local process pool (default) or one Ray task per seed",
    )
    p.add_argument(
        "--workers",
        type=int,
        help="with --seeds: parallel seeds (default min(seeds, CPU count))",
    )
    p.add_argument("--address", help="with --backend ray: address of a running Ray cluster")
    p.add_argument(
        "--out",
        default="runs/dqn",
        help="run folder, or with --seeds the parent of the seed folders (default runs/dqn)",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in --out (with --seeds: every seed folder) from its last checkpoint",
    )
    p.add_argument(
        "--scenario",
        choices=SCENARIOS,
        help="A, B, C, or mixed (one drawn per episode); default A; with --resume, the "
        "scenario from here on",
    )
    p.add_argument("--task", choices=TASKS, default="recover", help="recover (default) or track")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu", help="default cpu")
    p.add_argument("--max-steps", type=int, help="episode step limit (default: the env's)")
    p.add_argument(
        "--threads",
        type=int,
        help="torch threads (default: torch's; with --seeds: 1 per worker)",
    )
    p.add_argument(
        "--checkpoint-every",
        type=int,
        default=100,
        metavar="N",
        help="episodes between checkpoints (default 100; one is always written at the end)",
    )
    p.add_argument(
        "--snapshot-every",
        type=int,
        metavar="N",
        help="also keep the weights every N episodes in snapshots/ (default: none)",
    )
    p.add_argument(
        "--eval-every",
        type=int,
        metavar="N",
        help="every N episodes, play --eval-episodes greedy episodes and append the success "
        "rate to eval.csv (default: never)",
    )
    p.add_argument(
        "--eval-episodes",
        type=int,
        default=20,
        metavar="K",
        help="episodes per evaluation of --eval-every (default 20)",
    )
    p.add_argument(
        "--failed-start-replay",
        type=float,
        metavar="P",
        help="probability that an episode restarts from a failed start (default: the "
        "preset's); with --resume, from here on",
    )
    p.add_argument(
        "--hard-starts",
        type=float,
        metavar="P",
        help="probability that an episode starts with a large marker near the border "
        "(default: the preset's); not with --resume",
    )
    p.add_argument(
        "--init-from",
        metavar="MODEL",
        help="start the networks from this model's weights (.safetensors or checkpoint.pt); "
        "not with --resume or --seeds",
    )
    p.add_argument(
        "--learning-rate",
        type=float,
        metavar="LR",
        help="the optimiser's learning rate (default: the preset's); with --resume, from here on",
    )
    p.add_argument(
        "--epsilon-end",
        type=float,
        metavar="EPS",
        help="exploration rate once its decay is over (default: the preset's); with --resume, "
        "from here on",
    )
    p.add_argument(
        "--precision",
        choices=("fp32", "bf16"),
        help="the update's network passes in float32 or bfloat16 mixed precision (default: "
        "the preset's); not with --resume",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        dest="overrides",
        help="override any DQNConfig field (repeatable); VALUE is read as JSON, else as a "
        "string; not with --resume",
    )
    p.add_argument("--tensorboard", action="store_true", help="also write TensorBoard logs")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.set_defaults(func=run)
    return p


def _check_out(text: str) -> Path:
    if not text:
        raise ConfigurationError('--out must name a folder, got ""')
    out = Path(text)
    probe = out
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir() or not os.access(probe, os.W_OK | os.X_OK):
        raise ConfigurationError(f"--out {out} is not writable")
    return out


def _config(args: argparse.Namespace) -> Any:
    from lapctl.policies.dqn.config import DQNConfig

    overrides: dict[str, Any] = {"scenario": args.scenario or "A", "task": args.task}
    for key, value in (
        ("episodes", args.episodes),
        ("max_steps", args.max_steps),
        ("num_threads", args.threads),
        ("failed_start_replay", args.failed_start_replay),
        ("hard_start_fraction", args.hard_starts),
        ("learning_rate", args.learning_rate),
        ("epsilon_end", args.epsilon_end),
        ("precision", args.precision),
    ):
        if value is not None:
            overrides[key] = value
    overrides.update(_parse_overrides(args.overrides))
    config = DQNConfig.from_preset(args.preset, **overrides)
    if config.episodes > MAX_EPISODES:
        raise ConfigurationError(
            f"episodes must be in [1, {MAX_EPISODES}] (training episodes of one run), got "
            f"{config.episodes}"
        )
    return config


def _parse_overrides(items: list[str]) -> dict[str, Any]:
    """``FIELD=VALUE`` strings of ``--set`` as a dict (VALUE as JSON, else a string)."""
    out: dict[str, Any] = {}
    for item in items:
        field, sep, text = item.partition("=")
        field = field.strip()
        if not sep or not field:
            raise ConfigurationError(f"--set needs FIELD=VALUE, got {item!r}")
        try:
            value = json.loads(text)
        except ValueError:
            value = text
        out[field] = value
    return out


def _command(args: argparse.Namespace) -> str:
    """The ``lapctl train`` command line equivalent to ``args`` (for the records)."""
    words = ["lapctl", "train"]
    if not args.resume:
        words += ["--preset", args.preset, "--scenario", args.scenario or "A", "--task", args.task]
    elif args.scenario is not None:
        words += ["--scenario", args.scenario]
    for flag, value in (
        ("--episodes", args.episodes),
        ("--seeds", args.seeds),
        ("--backend", args.backend),
        ("--workers", args.workers),
        ("--address", args.address),
        ("--out", args.out),
        ("--device", args.device),
        ("--max-steps", None if args.resume else args.max_steps),
        ("--threads", args.threads),
        ("--checkpoint-every", args.checkpoint_every if args.checkpoint_every != 100 else None),
        ("--snapshot-every", args.snapshot_every),
        ("--eval-every", args.eval_every),
        ("--eval-episodes", args.eval_episodes if args.eval_every is not None else None),
        ("--failed-start-replay", args.failed_start_replay),
        ("--hard-starts", args.hard_starts),
        ("--init-from", args.init_from),
        ("--learning-rate", args.learning_rate),
        ("--epsilon-end", args.epsilon_end),
        ("--precision", None if args.resume else args.precision),
    ):
        if value is not None:
            words += [flag, str(value)]
    for item in args.overrides:
        words += ["--set", item]
    if args.resume:
        words.append("--resume")
    if args.tensorboard:
        words.append("--tensorboard")
    return shlex.join(words)


def _print_seed(r: Any) -> None:
    print(
        f"seed {r.seed}: {r.episodes} episodes ({r.total_steps} steps, {r.updates} updates) "
        f"in {r.wall_s:.1f} s; success over the last 100: {r.success_rate_100:.3f}, "
        f"mean return {r.mean_return_100:.3f}; run folder: {r.out_dir}",
        flush=True,
    )


def _run_seeds(args: argparse.Namespace, out: Path) -> int:
    from lapctl.policies.dqn.multiseed import parse_seeds, train_seeds

    seeds = parse_seeds(args.seeds)
    changing = (args.failed_start_replay, args.scenario, args.learning_rate, args.epsilon_end)
    if args.resume and any(v is not None for v in changing):
        raise ConfigurationError(
            "--failed-start-replay, --scenario, --learning-rate or --epsilon-end with "
            "--resume needs a single run, not --seeds"
        )
    if args.eval_every is not None or args.tensorboard:
        raise ConfigurationError("--eval-every and --tensorboard need a single run, not --seeds")
    if args.workers is not None and args.workers < 1:
        raise ConfigurationError(f"--workers must be >= 1, got {args.workers}")
    if args.threads is not None and args.threads < 1:
        raise ConfigurationError(f"--threads must be >= 1, got {args.threads}")
    backend = args.backend or "local"
    if args.address is not None and backend != "ray":
        raise ConfigurationError("--address needs --backend ray")
    result = train_seeds(
        None if args.resume else _config(args),
        out,
        seeds,
        backend=backend,
        workers=args.workers,
        address=args.address,
        episodes=args.episodes if args.resume else None,
        device=args.device,
        num_threads=args.threads or 1,
        command=_command(args),
        checkpoint_every=args.checkpoint_every,
        snapshot_every=args.snapshot_every or 0,
        on_seed_done=_print_seed,
    )
    print(
        f"trained {len(result.runs)} seeds in {result.wall_s:.1f} s ({backend}); "
        f"summary: {result.summary_path}"
        + (f"; curves: {result.curves_path}" if result.curves_path else "")
    )
    return 0


class ProgressCallback(Callback):
    """A tqdm progress bar over the run's episodes, with the log's running figures.

    Args:
        disable: Show nothing (``--no-progress``).
    """

    def __init__(self, disable: bool = False) -> None:
        self.disable = disable
        self._bar: Any = None

    def on_training_start(self, trainer: Any) -> None:  # noqa: D102
        from tqdm import tqdm

        self._bar = tqdm(
            total=trainer.config.episodes,
            initial=trainer.episode,
            desc="lapctl train",
            unit="ep",
            disable=self.disable,
            dynamic_ncols=True,
        )

    def on_episode_end(self, trainer: Any, row: dict[str, Any]) -> bool:  # noqa: D102
        self._bar.update(1)
        self._bar.set_postfix(
            success100=f"{row['success_rate_100']:.2f}",
            ret100=f"{row['mean_return_100']:.2f}",
            eps=f"{row['epsilon']:.2f}",
            sps=f"{row['steps_per_s']:.0f}",
        )
        return True

    def on_training_end(self, trainer: Any) -> None:  # noqa: D102
        if self._bar is not None:
            self._bar.close()
            self._bar = None


def _callbacks(args: argparse.Namespace) -> list[Callback]:
    """The callbacks of one run, from the flags."""
    from lapctl.policies.dqn.callbacks import (
        CheckpointCallback,
        EvalCallback,
        TensorBoardCallback,
    )

    callbacks: list[Callback] = [
        CheckpointCallback(args.checkpoint_every, snapshot_every=args.snapshot_every or 0)
    ]
    if args.eval_every is not None:
        callbacks.append(EvalCallback(args.eval_every, args.eval_episodes))
    if args.tensorboard:
        callbacks.append(TensorBoardCallback())
    callbacks.append(ProgressCallback(disable=args.no_progress))
    return callbacks


def run(args: argparse.Namespace) -> int:
    """Run ``lapctl train``; returns the exit status (0 on success)."""
    if args.seed is not None and args.seeds is not None:
        raise ConfigurationError("--seed and --seeds are exclusive: pass one of them")
    check_seed(args.seed, "--seed")  # the one seed rule of every command
    for flag, value, low in (
        ("--episodes", args.episodes, 1),
        ("--checkpoint-every", args.checkpoint_every, 1),
        ("--snapshot-every", args.snapshot_every, 0),
        ("--eval-every", args.eval_every, 1),
        ("--eval-episodes", args.eval_episodes, 1),
    ):
        if value is not None and value < low:
            raise ConfigurationError(f"{flag} must be >= {low}, got {value}")
    if args.episodes is not None and args.episodes > MAX_EPISODES:
        raise ConfigurationError(
            f"--episodes must be in [1, {MAX_EPISODES}] (training episodes of one run), got "
            f"{args.episodes}"
        )
    if args.seeds is None and (
        args.backend is not None or args.workers is not None or args.address is not None
    ):
        raise ConfigurationError("--backend, --workers and --address need --seeds")
    if args.resume and args.overrides:
        raise ConfigurationError(
            "--set cannot change a run on --resume: it keeps the configuration it was started "
            "with (--episodes, --scenario, --failed-start-replay, --learning-rate and "
            "--epsilon-end may change)"
        )
    if args.resume and (args.hard_starts is not None or args.init_from is not None):
        raise ConfigurationError(
            "--hard-starts and --init-from start a new run; a resumed run keeps its starts and "
            "its weights (start a new run with --init-from <run>/checkpoint.pt instead)"
        )
    if args.init_from is not None and args.seeds is not None:
        raise ConfigurationError("--init-from starts one run: pass --seed, not --seeds")
    if args.resume and args.precision is not None:
        raise ConfigurationError(
            "--precision cannot change on --resume: the run keeps the precision it was started with"
        )
    out = _check_out(args.out)
    if args.seeds is not None:
        return _run_seeds(args, out)
    from lapctl.policies.dqn.trainer import Trainer

    callbacks = _callbacks(args)  # bad values refused before anything is written
    if args.resume:
        trainer = Trainer.resume(
            out,
            episodes=args.episodes,
            device=args.device,
            failed_start_replay=args.failed_start_replay,
            scenario=args.scenario,
            learning_rate=args.learning_rate,
            epsilon_end=args.epsilon_end,
        )
    else:
        trainer = Trainer(
            _config(args), out, seed=args.seed or 0, device=args.device, init_from=args.init_from
        )
    result = trainer.train(callbacks=callbacks)
    print(
        f"trained {result.episodes} episodes ({result.total_steps} steps, {result.updates} "
        f"updates) in {result.wall_s:.1f} s; success over the last 100: "
        f"{result.success_rate_100:.3f}, mean return {result.mean_return_100:.3f}; "
        f"model: {result.model_path}"
    )
    return 0
