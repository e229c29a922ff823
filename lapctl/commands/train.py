"""``lapctl train``: train the DQN, log, checkpoint, and continue an interrupted run.

torch is imported only when the command runs, not when the parser is built.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any

from lapctl.errors import ConfigurationError
from lapctl.policies.dqn.config import PRESETS, SCENARIOS, TASKS

__all__ = ["add_parser", "run"]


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
        default=None,
        help="training episodes (default: the preset's); with --resume, the new total",
    )
    p.add_argument("--seed", type=int, default=0, help="the run's one seed (default 0)")
    p.add_argument("--out", default="runs/dqn", help="run folder (default runs/dqn)")
    p.add_argument(
        "--resume", action="store_true", help="continue the run in --out from its last checkpoint"
    )
    p.add_argument(
        "--scenario",
        choices=SCENARIOS,
        default="A",
        help="A, B, C, or mixed (one drawn per episode); default A",
    )
    p.add_argument("--task", choices=TASKS, default="recover", help="recover (default) or track")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu", help="default cpu")
    p.add_argument(
        "--max-steps", type=int, default=None, help="episode step limit (default: the env's)"
    )
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    p.add_argument(
        "--checkpoint-every",
        type=int,
        default=None,
        help="episodes between checkpoints (default: the preset's)",
    )
    p.add_argument("--tensorboard", action="store_true", help="also write TensorBoard logs")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.set_defaults(func=run)
    return p


def _check_out(out: Path) -> None:
    probe = out
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir() or not os.access(probe, os.W_OK | os.X_OK):
        raise ConfigurationError(f"--out {out} is not writable")


def run(args: argparse.Namespace) -> int:
    """Run ``lapctl train``; returns the exit status (0 on success)."""
    if args.episodes is not None and args.episodes < 1:
        raise ConfigurationError(f"--episodes must be >= 1, got {args.episodes}")
    if args.seed < 0:
        raise ConfigurationError(f"--seed must be >= 0, got {args.seed}")
    out = Path(args.out)
    _check_out(out)
    from lapctl.policies.dqn.config import DQNConfig
    from lapctl.policies.dqn.trainer import Trainer

    progress = not args.no_progress
    if args.resume:
        trainer = Trainer.resume(out, episodes=args.episodes, device=args.device, progress=progress)
    else:
        overrides: dict[str, Any] = {"scenario": args.scenario, "task": args.task}
        for key, value in (
            ("episodes", args.episodes),
            ("max_steps", args.max_steps),
            ("num_threads", args.threads),
            ("checkpoint_every", args.checkpoint_every),
        ):
            if value is not None:
                overrides[key] = value
        if args.tensorboard:
            overrides["tensorboard"] = True
        config = DQNConfig.from_preset(args.preset, **overrides)
        trainer = Trainer(config, out, seed=args.seed, device=args.device, progress=progress)
    result = trainer.train()
    print(
        f"trained {result.episodes} episodes ({result.total_steps} steps, {result.updates} "
        f"updates) in {result.wall_s:.1f} s; success over the last 100: "
        f"{result.success_rate_100:.3f}, mean return {result.mean_return_100:.3f}; "
        f"model: {result.model_path}"
    )
    return 0
