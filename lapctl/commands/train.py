"""``lapctl train``: train the DQN, log, checkpoint, and continue an interrupted run.

``--seed S`` trains one run in ``--out``; ``--seeds 1,2,3`` one run per seed
in ``--out/seed_<s>/`` (:mod:`lapctl.policies.dqn.multiseed`). Checkpoints,
snapshots, evaluation, TensorBoard and the progress bar
(:class:`ProgressCallback`, this layer's own) are callbacks built from the
flags; a run records their flags in ``callbacks.json``, and ``--resume`` takes
the recorded ones for each it is not given (:data:`CALLBACK_FLAGS`). The run
folder (with ``--seeds``, the parent and every seed folder) is
locked while the run writes it, so a second run or a resume into it exits with
status 2 and changes nothing. torch is imported only when the command runs.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from lapctl._validation import check_seed
from lapctl.commands._options import (
    check_at_least,
    check_in,
    check_named,
    check_writable,
    command_line,
)
from lapctl.errors import ConfigurationError
from lapctl.policies.dqn.callbacks import Callback
from lapctl.policies.dqn.config import DEMO_FLAGS, PRESETS, TASKS
from lapctl.task import FOCUSES

__all__ = ["add_parser", "run", "ProgressCallback", "MAX_EPISODES", "CALLBACK_FLAGS"]

#: The most training episodes of one run (``--episodes``, ``--set episodes=``):
#: 100 times the longest run recorded (the shipped models' 9500 and fewer).
MAX_EPISODES = 1_000_000

#: The callbacks' flags of one run (``args`` names) and their defaults. A run writes
#: their values to ``callbacks.json`` in its folder when it starts; ``--resume`` takes
#: the recorded value of each flag it is not given, so a resumed run keeps evaluating,
#: snapshotting and keeping its best as it was started to (a flag given on ``--resume``
#: changes it from there on, and is recorded). With ``--seeds`` the flags are the
#: command's own.
CALLBACK_FLAGS: dict[str, Any] = {
    "checkpoint_every": 100,
    "snapshot_every": None,
    "eval_every": None,
    "eval_episodes": 20,
    "keep_best": False,
    "eval_rules": False,
    "tensorboard": False,
}
#: Where a run records :data:`CALLBACK_FLAGS`' values.
_CALLBACKS_FILE = "callbacks.json"


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``train`` sub-command to ``subparsers``."""
    p = subparsers.add_parser(
        "train",
        help="train the DQN controller",
        description="Train the DQN of Yu et al. (2022) on the lapctl env (Algorithm 1).",
    )
    arg = p.add_argument
    arg(
        "--preset",
        choices=tuple(PRESETS),
        default="improved",
        help="hyperparameters: the paper's exactly, or the improved set (default)",
    )
    arg(
        "--episodes",
        type=int,
        help=f"training episodes, at most {MAX_EPISODES} (default: the preset's); with --resume, "
        "the new total",
    )
    arg("--seed", type=int, help="the run's one seed (default 0); not with --seeds")
    arg("--seeds", metavar="LIST", help="one run per seed in --out/seed_<s>/: 1,2,3 or 1-3")
    arg("--backend", choices=("local", "ray"), help="with --seeds: process pool (default) or Ray")
    arg("--workers", type=int, help="with --seeds: parallel seeds (default min(seeds, CPUs))")
    arg("--address", help="with --backend ray: address of a running Ray cluster")
    arg("--out", default="runs/dqn", help="run folder, or the parent of --seeds' (runs/dqn)")
    arg("--resume", action="store_true", help="continue the run(s) in --out from the checkpoint")
    arg(
        "--scenario",
        metavar="SCENARIO",
        help="A, B, C, D, mixed (one of A, B, C drawn per episode) or a mix written out, e.g. "
        "A,B,C,D (one of those drawn per episode); default A; with --resume, from here on",
    )
    arg("--task", choices=TASKS, help="recover (default) or track")
    arg(
        "--instruments",
        type=int,
        metavar="N",
        help="instruments in the scene: 1 (default, the paper's task) or 2 (the pair)",
    )
    arg(
        "--focus",
        choices=FOCUSES,
        help="--instruments 2: what the camera serves, midpoint (default: the pair), left or right",
    )
    arg("--device", choices=("cpu", "cuda"), default="cpu", help="default cpu")
    arg("--max-steps", type=int, help="episode step limit (default: the env's)")
    arg("--threads", type=int, help="torch threads (default: torch's; with --seeds: 1 each)")
    arg(
        "--checkpoint-every",
        type=int,
        metavar="N",
        help="episodes between checkpoints (default 100; one is always written at the end)",
    )
    arg("--snapshot-every", type=int, metavar="N", help="also keep the weights every N episodes")
    arg(
        "--eval-every",
        type=int,
        metavar="N",
        help="every N episodes, append the success rate of --eval-episodes greedy ones to eval.csv",
    )
    arg("--eval-episodes", type=int, metavar="K", help="--eval-every's episodes (20)")
    arg(
        "--keep-best",
        action="store_true",
        default=None,
        help="with --eval-every: keep the network of the best evaluation as best.safetensors "
        "(its metadata says the episode and success rate: lapctl.policies.dqn.callbacks.read_best)",
    )
    arg(
        "--eval-rules",
        action="store_true",
        default=None,
        help="with --eval-every: play the evaluations as lapctl eval does, through the "
        "controller's rules (blocked actions masked, loops avoided), not plain greedy",
    )
    arg(
        "--failed-start-replay",
        type=float,
        metavar="P",
        help="probability of restarting from a failed start (default: the preset's); with "
        "--resume, from here on",
    )
    arg(
        "--hard-starts",
        type=float,
        metavar="P",
        help="probability of a large marker near the border (default: the preset's)",
    )
    arg("--init-from", metavar="MODEL", help="start the networks from this model's weights")
    arg(
        "--learning-rate",
        type=float,
        metavar="LR",
        help="learning rate (default: the preset's); with --resume, from here on",
    )
    arg(
        "--epsilon-end",
        type=float,
        metavar="EPS",
        help="exploration rate after its decay (default: the preset's); with --resume, from here on",
    )
    arg(
        "--precision",
        choices=("fp32", "bf16"),
        help="the update's network passes in float32 or bfloat16 (default: the preset's)",
    )
    arg(
        "--randomize",
        action="store_true",
        default=None,
        help="scenario D's appearance randomisation in every D episode (needs D in --scenario)",
    )
    arg(
        "--augment-shift",
        type=int,
        metavar="PX",
        help="DrQ random shift: pad each sampled frame by PX pixels and crop it back at a random "
        "offset in every update (default: the preset's, 0: off; at most the image size / 8)",
    )
    arg(
        "--demo-episodes",
        type=int,
        metavar="N",
        help="DQfD: first let the ground-truth discrete IBVS play N demonstration episodes "
        "(a training-time signal, as the move labels) and learn from its successful ones "
        "(default 0: off)",
    )
    arg(
        "--demo-fraction",
        type=float,
        metavar="F",
        help="with --demo-episodes: share of each update's batch drawn from the "
        "demonstrations (default 0.25)",
    )
    arg(
        "--demo-margin",
        type=float,
        metavar="M",
        help="with --demo-episodes: the large-margin loss's margin (default 0.8)",
    )
    arg(
        "--demo-loss-weight",
        type=float,
        metavar="W",
        help="with --demo-episodes: weight of the large-margin loss (default 1)",
    )
    arg(
        "--pretrain-updates",
        type=int,
        metavar="K",
        help="with --demo-episodes: updates on the demonstrations alone before the first "
        "episode (default 0)",
    )
    arg(
        "--expert-label-weight",
        type=float,
        metavar="W",
        help="expert labels (DAgger-style): the ground-truth discrete IBVS labels every state "
        "of the agent's own episodes with its action (never taken), and each update adds W "
        "times the large-margin loss (margin --demo-margin) on the labelled ones; "
        "a training-time signal (default 0: off)",
    )
    arg(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        dest="overrides",
        help="override any DQNConfig field (repeatable); VALUE is read as JSON, else a string",
    )
    arg("--tensorboard", action="store_true", default=None, help="also write TensorBoard logs")
    arg("--no-progress", action="store_true", help="hide the progress bar")
    p.set_defaults(func=run)
    return p


#: The demonstration flags, by the config field each sets.


def _check_out(text: str) -> Path:
    return check_writable(Path(check_named(text, "--out")), "--out")


def _config(args: argparse.Namespace) -> Any:
    from lapctl.policies.dqn.config import DQNConfig

    overrides: dict[str, Any] = {}
    flags: dict[str, str] = {}  # the fields the flags given set, and those flags
    for key, flag, value in (
        ("scenario", "--scenario", args.scenario),
        ("task", "--task", args.task),
        ("episodes", "--episodes", args.episodes),
        ("max_steps", "--max-steps", args.max_steps),
        ("num_threads", "--threads", args.threads),
        ("failed_start_replay", "--failed-start-replay", args.failed_start_replay),
        ("hard_start_fraction", "--hard-starts", args.hard_starts),
        ("learning_rate", "--learning-rate", args.learning_rate),
        ("epsilon_end", "--epsilon-end", args.epsilon_end),
        ("precision", "--precision", args.precision),
        ("instruments", "--instruments", args.instruments),
        ("focus", "--focus", args.focus),
        ("randomize", "--randomize", args.randomize),
        ("augment_shift", "--augment-shift", args.augment_shift),
        *((field, flag, getattr(args, field)) for field, flag in DEMO_FLAGS.items()),
    ):
        if value is not None:
            overrides[key] = value
            flags[key] = flag
    for key, value in _parse_overrides(args.overrides).items():
        if key in flags:
            raise ConfigurationError(f"--set {key}= and {flags[key]} both set {key}: give it once")
        overrides[key] = value
    overrides.setdefault("scenario", "A")
    overrides.setdefault("task", "recover")
    config = DQNConfig.from_preset(args.preset, **overrides)
    check_in(config.episodes, "episodes", 1, MAX_EPISODES, "training episodes of one run")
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


def _figures(r: Any) -> str:
    """A run's totals and its last 100 episodes' figures, as both prints say them."""
    return (
        f"{r.episodes} episodes ({r.total_steps} steps, {r.updates} updates) in {r.wall_s:.1f} s; "
        f"success over the last 100: {r.success_rate_100:.3f}, mean return {r.mean_return_100:.3f}"
    )


def _print_seed(r: Any) -> None:
    print(f"seed {r.seed}: {_figures(r)}; run folder: {r.out_dir}", flush=True)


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
    check_at_least(args.workers, "--workers")
    check_at_least(args.threads, "--threads")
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
        command=command_line(args),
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


#: Demonstration episodes (``play``), or pretraining updates, between two progress lines.
_DEMO_LINE_EVERY = {"play": 25, "pretrain": 100}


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

    def on_demo_progress(  # noqa: D102
        self, trainer: Any, phase: str, done: int, total: int, figures: dict[str, float]
    ) -> None:
        # a line now and then above the episodes' bar, which starts at 0 meanwhile
        if self.disable or self._bar is None or (done % _DEMO_LINE_EVERY[phase] and done != total):
            return
        if phase == "play":
            text = f"demonstrations: {done}/{total} played, {int(figures['kept'])} successful kept"
        else:
            text = (
                f"pretraining on demonstrations: {done}/{total} updates, margin loss "
                f"{figures['demo_loss']:.3f}, agreement {figures['demo_agreement']:.2f}"
            )
        self._bar.write(text)

    def on_training_end(self, trainer: Any) -> None:  # noqa: D102
        if self._bar is not None:
            self._bar.close()
            self._bar = None


def _callback_flags(args: argparse.Namespace) -> None:
    """Fill each of :data:`CALLBACK_FLAGS` not given.

    On ``--resume`` of one run from its ``callbacks.json`` (printed), else (and for a
    run that has none) from the defaults.
    """
    recorded: dict[str, Any] = {}
    path = Path(args.out) / _CALLBACKS_FILE
    if args.resume and args.seeds is None:
        if path.is_file():
            recorded = _read_callback_flags(path)
        elif (Path(args.out) / "checkpoint.pt").is_file():
            print(
                f"{path} does not exist (a run started before lapctl recorded its callbacks): "
                "the callbacks are this command's flags",
                flush=True,
            )
    taken = []
    for name, default in CALLBACK_FLAGS.items():
        if getattr(args, name) is None:
            setattr(args, name, recorded.get(name, default))
            if recorded.get(name, default) != default:
                flag = "--" + name.replace("_", "-")
                taken.append(flag if recorded[name] is True else f"{flag} {recorded[name]}")
    if taken:
        print(f"resuming with the run's callbacks ({path}): {' '.join(taken)}", flush=True)


def _read_callback_flags(path: Path) -> dict[str, Any]:
    """``callbacks.json``'s flags, each of the type its flag takes, else a ConfigurationError."""
    try:
        recorded = json.loads(path.read_text())
        if not isinstance(recorded, dict) or set(recorded) - set(CALLBACK_FLAGS):
            raise ValueError(f"not an object of {', '.join(CALLBACK_FLAGS)}")
        for name, value in recorded.items():
            switch = isinstance(CALLBACK_FLAGS[name], bool)
            if switch and not isinstance(value, bool):
                raise ValueError(f"{name} must be true or false, got {value!r:.40}")
            least = 0 if name == "snapshot_every" else 1
            if not switch and not (
                (value is None and CALLBACK_FLAGS[name] is None)
                or (isinstance(value, int) and not isinstance(value, bool) and value >= least)
            ):
                raise ValueError(f"{name} must be a whole number >= {least}, got {value!r:.40}")
    except (OSError, ValueError) as exc:
        raise ConfigurationError(
            f"{path} does not hold the run's callback flags ({exc}); give them on the "
            "command line and delete the file"
        ) from exc
    return recorded


class _RecordCallbackFlags(Callback):
    """Writes the run's :data:`CALLBACK_FLAGS` to ``callbacks.json`` as it starts (the folder is locked)."""

    def __init__(self, args: argparse.Namespace) -> None:
        self.flags = {name: getattr(args, name) for name in CALLBACK_FLAGS}

    def on_training_start(self, trainer: Any) -> None:  # noqa: D102
        from lapctl._files import atomic_write_text

        text = json.dumps(self.flags, indent=1) + "\n"
        atomic_write_text(Path(trainer.out_dir) / _CALLBACKS_FILE, text)


def _callbacks(args: argparse.Namespace) -> list[Callback]:
    """The callbacks of one run, from the flags."""
    from lapctl.policies.dqn.callbacks import (
        CheckpointCallback,
        EvalCallback,
        TensorBoardCallback,
    )

    callbacks: list[Callback] = [
        _RecordCallbackFlags(args),
        CheckpointCallback(args.checkpoint_every, snapshot_every=args.snapshot_every or 0),
    ]
    if args.eval_every is not None:
        callbacks.append(
            EvalCallback(
                args.eval_every,
                args.eval_episodes,
                keep_best=args.keep_best,
                rules=args.eval_rules,
            )
        )
    if args.tensorboard:
        callbacks.append(TensorBoardCallback())
    callbacks.append(ProgressCallback(disable=args.no_progress))
    return callbacks


def run(args: argparse.Namespace) -> int:
    """Run ``lapctl train``; returns the exit status (0 on success)."""
    if args.seed is not None and args.seeds is not None:
        raise ConfigurationError("--seed and --seeds are exclusive: pass one of them")
    check_seed(args.seed, "--seed")  # the one seed rule of every command
    _callback_flags(args)
    check_at_least(args.episodes, "--episodes")
    check_at_least(args.checkpoint_every, "--checkpoint-every")
    check_at_least(args.snapshot_every, "--snapshot-every", 0)
    check_at_least(args.eval_every, "--eval-every")
    if args.keep_best and args.eval_every is None:
        raise ConfigurationError("--keep-best keeps the best evaluation: it needs --eval-every")
    if args.eval_rules and args.eval_every is None:
        raise ConfigurationError("--eval-rules is how evaluations play: it needs --eval-every")
    check_at_least(args.eval_episodes, "--eval-episodes")
    if args.episodes is not None:
        check_in(args.episodes, "--episodes", 1, MAX_EPISODES, "training episodes of one run")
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
    if args.resume and any(v is not None for v in (args.task, args.instruments, args.focus)):
        raise ConfigurationError(
            "--task, --instruments and --focus cannot change on --resume: the run keeps the "
            "task it was started with"
        )
    if args.resume and args.precision is not None:
        raise ConfigurationError(
            "--precision cannot change on --resume: the run keeps the precision it was started with"
        )
    if args.resume and (args.randomize is not None or args.augment_shift is not None):
        raise ConfigurationError(
            "--randomize and --augment-shift cannot change on --resume: the run keeps the "
            "randomisation and augmentation it was started with (start a new run with "
            "--init-from <run>/checkpoint.pt instead)"
        )
    if args.resume and any(getattr(args, f) is not None for f in DEMO_FLAGS):
        raise ConfigurationError(
            f"{', '.join(DEMO_FLAGS.values())} cannot change on --resume: the run keeps the "
            "demonstrations and expert labels it was started with (start a new run with "
            "--init-from <run>/checkpoint.pt instead)"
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
    print(f"trained {_figures(result)}; model: {result.model_path}")
    return 0
