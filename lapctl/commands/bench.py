"""``lapctl bench``: compare controllers on the benchmark cells and write the results.

``--suite scenarios|table2`` runs one of the paper's tables
(:mod:`lapctl.evaluation.suite`). ``--instruments 2`` plays the two-instrument
task (:doc:`/concepts/two_instruments`) with the controllers that run it.
Every finished batch is journalled (:class:`lapctl.evaluation.journal.RunJournal`),
so a cut-off run continues with ``--resume``. ``--record DIR`` also writes the first episodes of every
cell as ROS 2 bags (:doc:`/concepts/robot`); the results are unchanged.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import os
import sys
import warnings
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from tqdm import tqdm

from lapctl._files import atomic_write_text, locked_folder
from lapctl._provenance import git_commit, machine_info
from lapctl._signals import os_error_text
from lapctl._validation import check_seed, check_unique, choice
from lapctl.commands._options import (
    check_at_least,
    check_image_size,
    check_in,
    check_model_file,
    check_named,
    command_line,
    names,
)
from lapctl.commands._record import bag_name, check_bag_folder, require_ros
from lapctl.errors import ConfigurationError, OutputError
from lapctl.evaluation.backends import DEFAULT_CONNECT_TIMEOUT_S, WorkerLostError, probe_cluster
from lapctl.evaluation.cells import SCENARIOS, TASKS, TRAJECTORIES, make_cells
from lapctl.evaluation.controllers import (
    CONTROLLERS,
    DEFAULT_CONTROLLERS,
    PAIR_DEFAULT_CONTROLLERS,
    PAIR_ONLY_CONTROLLERS,
    check_dqn_instruments,
    dqn_image_size,
    parse_dqn_model,
    supports,
    unsupported,
)
from lapctl.evaluation.journal import (
    BatchKey,
    NothingToResumeError,
    ResumeCommitWarning,
    RunJournal,
    UnfinishedRunError,
    model_digests,
)
from lapctl.evaluation.report import check_out_dir, markdown_table, write_results
from lapctl.evaluation.runner import make_batches, run_cells
from lapctl.evaluation.suite import SUITES, Entry, suite_markdown, suite_results, suite_table
from lapctl.policies.dqn.export import RUNTIMES
from lapctl.task import BENCH_SCENARIOS, FOCUSES, PAIR_TRAJECTORIES

__all__ = [
    "add_parser",
    "run",
    "parse_dqn_models",
    "FULL_RECOVER_EPISODES",
    "FULL_TRACK_EPISODES",
    "MAX_EPISODES",
]

#: The paper's count of recovery tests per scenario (``--full``).
FULL_RECOVER_EPISODES = 5000
#: The paper's count of tracking tests per trajectory per scenario (``--full``).
FULL_TRACK_EPISODES = 500
#: Recovery episodes per cell without ``--episodes`` (``make bench`` takes about 2 min on 2 cores).
DEFAULT_RECOVER_EPISODES = 20
#: The most episodes a cell may play (``--episodes``, ``--track-episodes``): 20 times the
#: paper's count; a larger count is refused rather than allocated.
MAX_EPISODES = 100_000


def parse_dqn_models(value: str) -> dict[str, str]:
    """Parse ``--dqn-models paper=PATH,improved=PATH`` into ``{"paper": PATH, ...}``.

    >>> parse_dqn_models("paper=a.safetensors, improved=b.safetensors")
    {'paper': 'a.safetensors', 'improved': 'b.safetensors'}
    """
    models: dict[str, str] = {}
    for part in (p.strip() for p in value.split(",")):
        if not part:
            continue
        name, sep, path = part.partition("=")
        if not sep or not name or not path:
            raise ConfigurationError(f"--dqn-models takes NAME=PATH[,NAME=PATH], got {value!r}")
        if name in models:
            raise ConfigurationError(f"--dqn-models names {name!r} twice")
        models[name] = path
    if not models:
        raise ConfigurationError("--dqn-models needs at least one NAME=PATH")
    return models


def add_parser(sub: Any) -> None:
    """Add the ``bench`` sub-command."""
    p = sub.add_parser(
        "bench",
        help="compare controllers on the benchmark cells",
        description="Play every cell (controller x task x scenario x trajectory) and write "
        "results.json, results.csv, results.md and plots to --out; --suite runs one of the "
        "paper's tables.",
    )
    arg = p.add_argument
    arg(
        "--suite",
        choices=list(SUITES),
        help="the paper's scenario table (recovery in A, B, C) or its Table 2 (tracking per "
        "trajectory): every controller that runs the task, and suite.json / suite.md",
    )
    arg(
        "--controllers",
        type=names,
        help=f"from: {', '.join(CONTROLLERS)} (default: {','.join(DEFAULT_CONTROLLERS)}; "
        f"--instruments 2: {','.join(PAIR_DEFAULT_CONTROLLERS)}; with --suite: every one that "
        "runs the task, and dqn-fine-tuned with --dqn-fine-tuned)",
    )
    arg("--tasks", type=names, help=f"{', '.join(TASKS)} (default: both; --suite sets the task)")
    arg(
        "--scenarios",
        type=names,
        default=list(BENCH_SCENARIOS),
        help=f"from {', '.join(SCENARIOS)} (default: {','.join(BENCH_SCENARIOS)})",
    )
    arg(
        "--trajectories",
        type=names,
        help=f"{', '.join(TRAJECTORIES)} (default: all; --instruments 2 adds "
        f"{', '.join(t for t in PAIR_TRAJECTORIES if t not in TRAJECTORIES)})",
    )
    arg(
        "--instruments",
        type=int,
        default=1,
        metavar="N",
        help="instruments in the scene: 1 (default, the paper's task) or 2 (the pair: both kept "
        "in view; dqn needs --dqn-model, a model trained on the pair, and does not run "
        "scenario C, where the IBVS controllers track both tips)",
    )
    arg(
        "--focus",
        choices=list(FOCUSES),
        default="midpoint",
        help="--instruments 2: what the camera serves (default midpoint: the pair)",
    )
    arg(
        "--arms",
        type=names,
        help="the arms holding the scope, comma-separated: lapctl-8 (default; its RCM is "
        "mechanical), lbr-iiwa, panda (RCM held by a QP); every cell runs on each",
    )
    arg(
        "--scope-angles",
        type=names,
        help="scope angles in degrees, comma-separated, from 0, 30, 45 (default 0); an "
        "oblique scope adds the roll actions",
    )
    arg(
        "--episodes",
        type=int,
        help=f"episodes per recovery cell (default {DEFAULT_RECOVER_EPISODES}; --full: "
        f"{FULL_RECOVER_EPISODES})",
    )
    arg(
        "--track-episodes",
        type=int,
        help=f"per tracking cell (default: episodes/5, at least 1; --full: {FULL_TRACK_EPISODES})",
    )
    arg("--full", action="store_true", help="the paper's counts (5000 recovery, 500 tracking)")
    arg("--seed", type=int, default=0, help="one seed for every episode (default 0)")
    arg("--backend", choices=["local", "ray"], default="local", help="local process pool or Ray")
    arg("--workers", type=int, default=os.cpu_count() or 1, help="worker processes (default: CPUs)")
    arg("--address", help="address of a running Ray cluster (--backend ray)")
    arg(
        "--connect-timeout",
        type=float,
        metavar="SECONDS",
        help=f"--address: give up joining after about this long ({DEFAULT_CONNECT_TIMEOUT_S:g})",
    )
    arg("--batch-size", type=int, default=10, help="episodes per task sent to a worker (10)")
    arg("--image-size", type=int, default=128, help="observation size in px (default 128)")
    arg(
        "--dqn-model",
        metavar="PATH | A=PATH,B=PATH,C=PATH",
        help="DQN checkpoint instead of the shipped model, or one per scenario",
    )
    arg(
        "--dqn-models",
        metavar="NAME=PATH,...",
        help="--suite: several DQN checkpoints side by side, labelled dqn-NAME",
    )
    arg(
        "--dqn-fine-tuned",
        action="store_true",
        help="each scenario's shipped fine-tuned DQN; with --suite the extra column "
        "dqn-fine-tuned (--controllers dqn-fine-tuned: that column alone)",
    )
    arg(
        "--dqn-precision",
        choices=["fp32", "bf16"],
        default="fp32",
        help="the DQN's convolutions in float32 (default) or bfloat16",
    )
    arg(
        "--dqn-runtime",
        choices=list(RUNTIMES),
        default="torch",
        help="what runs the DQN: torch (default) or ONNX Runtime (pip install 'lapctl[onnx]')",
    )
    arg("--out", default="bench-out", help="output folder (default: bench-out)")
    arg("--resume", action="store_true", help="continue the unfinished run in --out")
    arg(
        "--record",
        metavar="DIR",
        help="also write the first episode of every cell as a ROS 2 bag under DIR, named "
        "CONTROLLER_TASK_SCENARIO[_TRAJECTORY]_seedSEED (pip install 'lapctl[ros]')",
    )
    arg("--record-episodes", type=int, metavar="N", help="--record: the first N episodes (1)")
    arg(
        "--record-format",
        choices=["raw", "png"],
        help="--record: frames as sensor_msgs/Image rgb8 (raw, default) or lossless PNG",
    )
    arg(
        "--randomize",
        action="store_true",
        help="scenario D's appearance randomisation (a look drawn from each episode's seed, "
        "uniform within the ranges): needs --scenarios D; recorded in each cell's options",
    )
    arg(
        "--randomize-edges",
        action="store_true",
        help="--randomize with every number at one end of its range (the ranges' corners)",
    )
    arg("--no-plots", action="store_true", help="skip the PNG plots")
    arg("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def _episode_counts(args: argparse.Namespace) -> tuple[int, int]:
    if args.full:
        given = [
            f
            for f, v in (("--episodes", args.episodes), ("--track-episodes", args.track_episodes))
            if v is not None
        ]
        if given:
            raise ConfigurationError(
                f"--full sets the paper's counts ({FULL_RECOVER_EPISODES} recovery, "
                f"{FULL_TRACK_EPISODES} tracking episodes per cell): drop {' and '.join(given)}, "
                "or --full"
            )
    recover_n = args.episodes
    if recover_n is None:
        recover_n = FULL_RECOVER_EPISODES if args.full else DEFAULT_RECOVER_EPISODES
    check_in(recover_n, "--episodes", 1, MAX_EPISODES, "episodes per cell")
    track_n = args.track_episodes
    if track_n is None:
        track_n = FULL_TRACK_EPISODES if args.full else max(1, recover_n // 5)
    check_in(track_n, "--track-episodes", 1, MAX_EPISODES, "episodes per cell")
    return recover_n, track_n


def _check_connect_timeout(args: argparse.Namespace) -> float:
    timeout = args.connect_timeout
    if timeout is None:
        return DEFAULT_CONNECT_TIMEOUT_S
    if args.address is None:
        raise ConfigurationError(
            "--connect-timeout bounds joining a Ray cluster: it needs --address"
        )
    if not math.isfinite(timeout) or timeout <= 0:
        raise ConfigurationError(f"--connect-timeout must be seconds > 0, got {timeout:g}")
    return float(timeout)


def run(args: argparse.Namespace) -> int:
    """Run the benchmark (or, with ``args.suite``, a suite); returns the exit status."""
    # every argument is checked before --out is made: a refused run leaves nothing on disk
    check_seed(args.seed, "--seed", allow_none=False)  # named as the flag the user typed
    check_named(args.out, "--out")
    if args.address is not None and args.backend != "ray":
        raise ConfigurationError("--address joins a Ray cluster: it needs --backend ray")
    timeout = _check_connect_timeout(args)
    check_image_size(args.image_size)
    if args.backend == "ray" and args.address is not None:
        probe_cluster(args.address, timeout)  # an address that answers nothing: before --out
    check_at_least(args.workers, "--workers")
    check_at_least(args.batch_size, "--batch-size")
    args.env_options = _env_options(args)
    args.hardware = _hardware(args)
    args.record_plan = _check_record(args)
    if args.suite is None and args.dqn_models is not None:
        raise ConfigurationError(
            "--dqn-models runs DQN checkpoints side by side in a suite: it needs --suite"
        )
    plan = _suite_plan(args) if args.suite is not None else _bench_plan(args)
    return _play(args, plan)


def _env_options(args: argparse.Namespace) -> dict[str, Any]:
    """The env options of every cell, from ``--instruments``, ``--focus`` and ``--randomize``.

    ``{}``: the defaults.
    """
    return {**_pair_options(args), **_randomize_option(args)}


def _randomize_option(args: argparse.Namespace) -> dict[str, Any]:
    """``{"randomize": True}`` with ``--randomize`` (scenario D's cells only), else ``{}``.

    ``--randomize-edges`` adds ``appearance_edges``.
    """
    if not (args.randomize or args.randomize_edges):
        return {}
    if args.suite is not None:
        raise ConfigurationError(
            f"--suite {args.suite} is one of the paper's tables, in scenarios A to C: "
            "--randomize (scenario D's appearance randomisation) needs --scenarios D"
        )
    others = [s for s in args.scenarios if s != "D"]
    if others:
        raise ConfigurationError(
            "--randomize is scenario D's appearance randomisation; scenario "
            f"{', '.join(dict.fromkeys(others))} has none: pass --scenarios D (and bench "
            "the others in a run without --randomize)"
        )
    return {"randomize": True, **({"appearance_edges": True} if args.randomize_edges else {})}


def _pair_options(args: argparse.Namespace) -> dict[str, Any]:
    """``instruments`` and ``focus`` from ``--instruments`` and ``--focus`` (``{}``: one)."""
    from lapctl.task import INSTRUMENT_COUNTS

    if args.instruments not in INSTRUMENT_COUNTS:
        raise ConfigurationError(
            f"--instruments must be 1 or 2 (instruments in the scene), got {args.instruments}"
        )
    if args.instruments == 1:
        if args.focus != "midpoint":
            raise ConfigurationError(
                f"--focus {args.focus} chooses which of two instruments the camera serves: it "
                "needs --instruments 2"
            )
        return {}
    if args.suite is not None:
        raise ConfigurationError(
            f"--suite {args.suite} is one of the paper's tables, with one instrument: drop "
            "--instruments 2, or --suite"
        )
    return {"instruments": args.instruments, "focus": args.focus}


def _hardware(args: argparse.Namespace) -> list[dict[str, Any]]:
    """The (arm, scope angle) of each copy of the cells, as env options (``[{}]``: the default)."""
    from lapctl.evaluation.cells import cell_options

    arms = ["lapctl-8"] if args.arms is None else args.arms
    texts: list[Any] = ["0"] if args.scope_angles is None else args.scope_angles
    angles = []
    for text in texts:
        try:
            angles.append(int(text))
        except ValueError:
            raise ConfigurationError(
                f"--scope-angles takes whole degrees (0, 30, 45), got {text!r}"
            ) from None
    check_unique(arms, "arms")
    check_unique(angles, "scope angles")  # after int(): "0,00" is one angle twice
    out = [
        dict(cell_options({"arm": arm, "scope_angle_deg": angle}))
        for arm in arms
        for angle in angles
    ]
    if out != [{}] and args.suite is not None:
        raise ConfigurationError(
            f"--suite {args.suite} is one of the paper's tables, on its arm and 0 deg scope: "
            "drop --arms/--scope-angles, or --suite"
        )
    return out


@dataclasses.dataclass
class _Plan:
    """What a run plays: its columns, their cells and batches, and the journal's plan."""

    name: str  # the progress bar's, and a suite's name in its records
    cells: list[tuple[str, Any]]  # (label, cell) in the order of the records
    batches: list[Any]
    labels: list[str]  # each batch's column
    keys: list[Any]
    journal: dict[str, Any]
    meta: dict[str, Any]  # the record's settings: before the timing, and after it
    meta_tail: dict[str, Any]
    suite: bool


def _batches(
    args: argparse.Namespace,
    entries: Sequence[Any],
    tasks: Sequence[str],
    trajectories: Sequence[str],
    counts: tuple[int, int],
    key_label: bool,
) -> tuple[list[tuple[str, Any]], list[Any], list[str], list[Any]]:
    """Every entry's cells, its batches (numbered in order), their labels and journal keys.

    A cell its controller cannot run is left out: silently for a task it does not run
    (the gate in recovery), with a note for any other reason (with two instruments,
    scenario C's vision controllers); none left is an error.
    """
    cells: list[tuple[str, Any]] = []
    batches: list[Any] = []
    labels: list[str] = []
    skipped: dict[str, None] = {}  # the reasons, in order, once each
    notes: dict[str, None] = {}  # cells that run, with a remark
    for entry in entries:
        mine = []
        trained = _dqn_trained(entry.dqn_model) if entry.controller == "dqn" else None
        dqn_roll = trained is not None and trained["roll"]
        for c in [
            cell
            for hw in args.hardware
            for cell in make_cells(
                [entry.controller],
                list(tasks),
                args.scenarios,
                list(trajectories),
                {**args.env_options, **hw},
            )
        ]:
            why = unsupported(c, dqn_roll=dqn_roll)
            if why is None:
                mine.append(c)
                hw_cell = (c.option("arm"), c.option("scope_angle_deg"))
                if trained is not None and hw_cell != (trained["arm"], trained["scope_angle_deg"]):
                    notes[
                        f"the dqn model was trained on {trained['arm']} with a "
                        f"{trained['scope_angle_deg']} deg scope; it also plays {hw_cell[0]} with "
                        f"a {hw_cell[1]} deg scope (another arm or scope than it saw)"
                    ] = None
            elif supports(c.controller, c.task):
                skipped[why] = None
        cells += [(entry.label, c) for c in mine]
        for b in make_batches(
            mine,
            lambda c: counts[0] if c.task == "recover" else counts[1],
            args.seed,
            args.batch_size,
            entry.dqn_model,
            args.image_size,
            args.dqn_precision,
            args.dqn_runtime,
        ):
            labels.append(entry.label)
            batches.append(dataclasses.replace(b, index=len(batches)))
    for why in skipped:
        print(f"note: {why}; its cells are left out", file=sys.stderr)
    for remark in notes:
        print(f"note: {remark}", file=sys.stderr)
    if not cells:
        raise ConfigurationError(
            "no cell left to run" + (f": {'; '.join(skipped)}" if skipped else "")
        )
    batches = _with_recording(batches, labels, args.record_plan)
    keys = [
        BatchKey.of(b, label if key_label else "") for b, label in zip(batches, labels, strict=True)
    ]
    return cells, batches, labels, keys


def _bench_plan(args: argparse.Namespace) -> _Plan:
    from lapctl.policies.dqn.policy import DEFAULT_MODEL_PATH, shipped_model_path
    from lapctl.task import PAIR_TRAJECTORIES

    pair = args.env_options.get("instruments", 1) == 2
    default_controllers = PAIR_DEFAULT_CONTROLLERS if pair else DEFAULT_CONTROLLERS
    controllers = list(default_controllers if args.controllers is None else args.controllers)
    tasks = list(TASKS if args.tasks is None else args.tasks)
    default_trajectories = PAIR_TRAJECTORIES if pair else TRAJECTORIES
    trajectories = list(default_trajectories if args.trajectories is None else args.trajectories)
    for c in controllers:
        choice(c, CONTROLLERS, "controller")
    check_unique(controllers, "controllers")
    _check_instruments(controllers, args.instruments)
    recover_n, track_n = _episode_counts(args)
    dqn_model = None if args.dqn_model is None else parse_dqn_model(args.dqn_model)
    if args.dqn_fine_tuned:
        if dqn_model is not None:
            raise ConfigurationError("--dqn-fine-tuned and --dqn-model are exclusive")
        dqn_model = {s: str(shipped_model_path(s)) for s in args.scenarios}
    if "dqn" in controllers and dqn_model is None and not DEFAULT_MODEL_PATH.is_file():
        print(
            f"note: no shipped DQN model at {DEFAULT_MODEL_PATH}; the dqn controller is skipped "
            "(train one with `lapctl train` and pass --dqn-model)",
            file=sys.stderr,
        )
        controllers.remove("dqn")
        if not controllers:
            raise ConfigurationError("no controller left to run")
    per_scenario = dqn_model if isinstance(dqn_model, dict) else {"": dqn_model}
    for scenario, path in per_scenario.items():
        if path is not None:
            check_model_file(path, f"--dqn-model {(f'{scenario}={path}' if scenario else path)!r}")
    has_dqn = "dqn" in controllers
    if dqn_model is not None and not has_dqn:
        flag = "--dqn-fine-tuned" if args.dqn_fine_tuned else "--dqn-model"
        raise _no_dqn(flag, controllers)
    if isinstance(dqn_model, dict) and has_dqn:
        missing = [s for s in args.scenarios if s not in dqn_model]
        if missing:
            raise ConfigurationError(
                f"--dqn-model gives no model for scenario {', '.join(missing)}; name one per "
                f"scenario run (A=PATH,B=PATH,C=PATH) or pass --scenarios "
                f"{','.join(s for s in args.scenarios if s in dqn_model) or 'A'}"
            )
    for path in per_scenario.values() if has_dqn else ():
        _check_dqn_model(path, args.image_size, args.instruments, args.focus)
    # every batch carries the model, as the journals written so far name it
    entries = [Entry(c, c, dqn_model) for c in controllers]
    cells, batches, labels, keys = _batches(
        args, entries, tasks, trajectories, (recover_n, track_n), key_label=False
    )
    dqn_used = dqn_model or (str(DEFAULT_MODEL_PATH) if has_dqn else None)
    journal = {
        "run": "lapctl bench",
        # only with two instruments: journals written before the option resume as they were
        **({"env_options": args.env_options} if args.env_options else {}),
        # only off the default arm and scope, for the same reason
        **({"hardware": args.hardware} if args.hardware != [{}] else {}),
        "cells": [c.key for _, c in cells],
        "recover_episodes": recover_n,
        "track_episodes": track_n,
        "seed": args.seed,
        "batch_size": args.batch_size,
        "image_size": args.image_size,
        "dqn_model": dqn_used,
        "dqn_precision": args.dqn_precision if has_dqn else None,
        # only where it is not torch: journals written before the option resume as they were
        **({"dqn_runtime": args.dqn_runtime} if has_dqn and args.dqn_runtime != "torch" else {}),
        "dqn_model_sha256": model_digests(dqn_used) if has_dqn else {},
    }
    meta = {"recover_episodes": recover_n, "track_episodes": track_n, **args.env_options}
    if args.hardware != [{}]:
        meta["hardware"] = args.hardware
    tail = {
        "dqn_model": dqn_used,
        "dqn_precision": args.dqn_precision if has_dqn else None,
        "dqn_runtime": args.dqn_runtime if has_dqn else None,
    }
    return _Plan("lapctl bench", cells, batches, labels, keys, journal, meta, tail, suite=False)


def _check_dqn_model(path: str | None, image_size: int, instruments: int, focus: str) -> None:
    """Refuse, before any episode, a DQN model (``None``: the shipped one) that cannot play the run.

    Its frames must be ``--image-size`` and it must have been trained for the run's
    instruments and focus (:func:`~lapctl.evaluation.controllers.check_dqn_instruments`): a
    model trained on one instrument plays only one, a pair's only the pair (and its focus).
    """
    size = dqn_image_size(path)
    if size != image_size:
        raise ConfigurationError(
            f"the DQN model takes {size} px frames but --image-size is "
            f"{image_size}; pass --image-size {size} or another model"
        )
    check_dqn_instruments(path, instruments, focus)


def _dqn_trained(model: str | dict[str, str] | None) -> dict[str, Any]:
    """What the DQN model (or the first per-scenario one) was trained on; their roll must agree."""
    from lapctl.evaluation.controllers import dqn_model_hardware

    paths = list(model.values()) if isinstance(model, dict) else [model]
    trained = [dqn_model_hardware(p) for p in paths]
    if len({t["roll"] for t in trained}) > 1:
        raise ConfigurationError(
            "--dqn-model: the per-scenario models differ in their actions (some have roll+ "
            "and roll-, some not): give models trained alike"
        )
    return trained[0]


def _check_instruments(controllers: Sequence[str], instruments: int) -> None:
    """Refuse a controller that runs no cell with ``instruments`` (autocamera with 1)."""
    from lapctl.evaluation.cells import Cell, cell_options
    from lapctl.evaluation.controllers import unsupported

    options = cell_options({"instruments": instruments})
    for c in controllers:
        why = unsupported(Cell(c, "track", "A", options=options))  # a cell every controller runs
        if why is not None:
            raise ConfigurationError(f"--instruments {instruments}: {why}")


def _no_dqn(flag: str, controllers: Sequence[str]) -> ConfigurationError:
    return ConfigurationError(
        f"{flag} chooses the dqn controller's model, but --controllers "
        f"{','.join(controllers)} has no dqn: add dqn to --controllers, or drop {flag}"
    )


def _suite_plan(args: argparse.Namespace) -> _Plan:
    from lapctl.policies.dqn.policy import DEFAULT_MODEL_PATH

    suite = SUITES[args.suite]
    if args.tasks is not None:
        raise ConfigurationError(f"--suite {args.suite} plays the {suite.task} task; drop --tasks")
    if suite.task == "recover" and args.trajectories is not None:
        raise ConfigurationError(
            f"--trajectories belongs to tracking; --suite {args.suite} plays recovery"
        )
    trajectories = (
        list(suite.trajectories if args.trajectories is None else args.trajectories)
        if suite.task == "track"
        else []
    )
    counts = _episode_counts(args)
    episodes = counts[0] if suite.task == "recover" else counts[1]
    entries = _entries(
        suite.task,
        args.controllers,
        None if args.dqn_model is None else parse_dqn_model(args.dqn_model),
        None if args.dqn_models is None else parse_dqn_models(args.dqn_models),
        args.image_size,
        list(args.scenarios) if args.dqn_fine_tuned else None,
    )
    for entry in entries:  # each DQN column's model(s), checked as a plain bench checks its own
        if entry.controller != "dqn" or entry.label == "dqn-fine-tuned":  # (shipped, checked)
            continue
        given = entry.dqn_model
        for path in given.values() if isinstance(given, dict) else [given]:
            _check_dqn_model(path, args.image_size, args.instruments, args.focus)
    cells, batches, labels, keys = _batches(
        args, entries, [suite.task], trajectories, (episodes, episodes), key_label=True
    )
    has_dqn = any(e.controller == "dqn" for e in entries)
    columns = [dataclasses.asdict(e) for e in entries]
    journal = {
        "suite": suite.name,
        "task": suite.task,
        "controllers": columns,
        "scenarios": list(args.scenarios),
        "trajectories": trajectories,
        "episodes_per_cell": episodes,
        "seed": args.seed,
        "batch_size": args.batch_size,
        "image_size": args.image_size,
        # the weights, not only their paths
        "model_sha256": {
            e.label: model_digests(e.dqn_model if e.dqn_model is not None else DEFAULT_MODEL_PATH)
            for e in entries
            if e.controller == "dqn"
        },
        # only where not the default: journals written before these options resume as they were
        **(
            {"dqn_precision": args.dqn_precision}
            if has_dqn and args.dqn_precision != "fp32"
            else {}
        ),
        **({"dqn_runtime": args.dqn_runtime} if has_dqn and args.dqn_runtime != "torch" else {}),
    }
    meta = {"episodes_per_cell": episodes, "image_size": args.image_size, "controllers": columns}
    return _Plan(suite.name, cells, batches, labels, keys, journal, meta, {}, suite=True)


def _entries(
    task: str,
    controllers: Sequence[str] | None,
    dqn_model: str | dict[str, str] | None,
    dqn_models: Mapping[str, str] | None,
    image_size: int,
    fine_tuned_scenarios: Sequence[str] | None,
) -> list[Any]:
    """A suite's columns: ``controllers`` (``None``: all that run ``task``), DQNs labelled."""
    from lapctl.policies.dqn.policy import DEFAULT_MODEL_PATH

    if dqn_model is not None and dqn_models is not None:
        raise ConfigurationError("--dqn-model and --dqn-models are exclusive")
    every = [c for c in CONTROLLERS if c not in PAIR_ONLY_CONTROLLERS]  # a suite: one instrument
    asked = every if controllers is None else list(controllers)
    for c in asked:
        choice(c, (*CONTROLLERS, "dqn-fine-tuned"), "controller")
    _check_instruments(asked, 1)
    if "dqn-fine-tuned" in asked and fine_tuned_scenarios is None:
        raise ConfigurationError("--controllers dqn-fine-tuned needs --dqn-fine-tuned")
    if "dqn-fine-tuned" in asked and "dqn" not in asked and (dqn_model or dqn_models):
        raise ConfigurationError(
            "--dqn-model and --dqn-models choose the dqn controller's model; "
            "--controllers dqn-fine-tuned alone runs the shipped fine-tuned ones"
        )
    if "dqn" not in asked and (dqn_model or dqn_models):
        raise _no_dqn("--dqn-model" if dqn_model else "--dqn-models", asked)
    if "dqn" not in asked and "dqn-fine-tuned" not in asked and fine_tuned_scenarios is not None:
        raise ConfigurationError(
            f"--dqn-fine-tuned runs the shipped fine-tuned DQNs, but --controllers "
            f"{','.join(asked)} has neither dqn nor dqn-fine-tuned: add one, or drop --dqn-fine-tuned"
        )
    entries: list[Entry] = []
    for c in asked:
        if c == "dqn-fine-tuned":  # the fine-tuned models alone, without the shipped one
            if "dqn" not in asked:
                entries.append(_fine_tuned_entry(fine_tuned_scenarios or [], image_size))
            continue
        if not supports(c, task):
            if controllers is not None:
                raise ConfigurationError(f"controller {c!r} does not run the {task!r} task")
            continue
        if c != "dqn":
            entries.append(Entry(c, c))
        elif dqn_models is not None:
            for name, path in dqn_models.items():
                check_model_file(path, f"--dqn-models {f'{name}={path}'!r}")
                entries.append(Entry(f"dqn-{name}", "dqn", str(path)))
        elif dqn_model is not None:
            for path in dqn_model.values() if isinstance(dqn_model, dict) else [dqn_model]:
                check_model_file(path, f"--dqn-model {path!r}")
            entries.append(Entry("dqn", "dqn", dqn_model))
        elif not DEFAULT_MODEL_PATH.is_file():
            print(
                f"note: no shipped DQN model at {DEFAULT_MODEL_PATH}; the dqn controller is "
                "skipped (pass --dqn-model or --dqn-models)",
                file=sys.stderr,
            )
        elif dqn_image_size() == image_size:
            entries.append(Entry("dqn", "dqn", None))
        else:
            print(
                f"note: the shipped DQN takes {dqn_image_size()} px frames, not {image_size}; "
                "the dqn controller is skipped",
                file=sys.stderr,
            )
        if c == "dqn" and fine_tuned_scenarios is not None:
            entries.append(_fine_tuned_entry(fine_tuned_scenarios, image_size))
    if not entries:
        raise ConfigurationError("no controller left to run")
    return entries


def _fine_tuned_entry(scenarios: Sequence[str], image_size: int) -> Any:
    """``dqn-fine-tuned``: in each scenario the shipped model fine-tuned for it, if any."""
    from lapctl.policies.dqn.policy import shipped_model_path

    per_scenario = {s: str(shipped_model_path(s)) for s in scenarios}
    for s, path in per_scenario.items():
        if not Path(path).is_file():
            raise ConfigurationError(f"no shipped DQN model for scenario {s} at {path}")
        size = dqn_image_size(path)  # reads the file: once per model
        if size != image_size:
            raise ConfigurationError(
                f"the shipped DQN for scenario {s} takes {size} px frames, not "
                f"{image_size}: --dqn-fine-tuned needs --image-size {size}"
            )
    return Entry("dqn-fine-tuned", "dqn", per_scenario)


def _play(args: argparse.Namespace, plan: _Plan) -> int:
    """Play ``plan`` journalled in ``--out``, then write its records and print its table."""
    out, grouped, journal, timing = _run_journaled(args, plan)
    summaries, rows = suite_results(plan.cells, grouped, args.image_size)
    meta = {
        **({"suite": plan.name} if plan.suite else {}),
        "command": timing.pop("command"),
        "commit": timing.pop("commit"),
        "machine": machine_info(),
        **{k: getattr(args, k) for k in ("seed", "backend", "workers")},
        **plan.meta,
        **timing,
        **plan.meta_tail,
        **_record_meta(args.record_plan),
    }
    table = (
        suite_table(rows)
        if plan.suite
        else markdown_table(summaries, spread=args.env_options.get("focus") == "midpoint")
    )
    with _records(out, journal):
        write_results(summaries, out, meta, plots=not args.no_plots)
        if plan.suite:
            text = json.dumps({"meta": meta, "rows": rows}, indent=1) + "\n"
            atomic_write_text(out / "suite.json", text)
            atomic_write_text(out / "suite.md", suite_markdown(plan.name, meta, table))
    print(table)
    episodes = sum(len(b.seeds) for b in plan.batches)
    print(
        f"{episodes} episode{'s' * (episodes != 1)} in {timing['wall_s']:.1f} s ({args.backend}, "
        f"{args.workers} worker{'s' * (args.workers != 1)}); "
        f"{'' if plan.suite else 'results in '}{out}/"
    )
    return 0


# ---------------------------------------------------------------- recording episodes


@dataclasses.dataclass(frozen=True)
class _RecordPlan:
    """``--record DIR``: the first ``episodes_per_cell`` of every cell, as bags under ``folder``."""

    folder: Path
    episodes_per_cell: int
    image_format: str


def _check_record(args: argparse.Namespace) -> _RecordPlan | None:
    """``--record`` and its options, checked before anything is written (nothing is made here)."""
    record, episodes, image_format = args.record, args.record_episodes, args.record_format
    if record is None:
        for flag, value in (("--record-episodes", episodes), ("--record-format", image_format)):
            if value is not None:
                raise ConfigurationError(
                    f"{flag} belongs to --record DIR: add --record, or drop it"
                )
        return None
    episodes = check_in(
        1 if episodes is None else episodes,
        "--record-episodes",
        1,
        MAX_EPISODES,
        "episodes per cell",
    )
    folder = check_bag_folder(record, "--record")
    if folder.resolve() == Path(args.out).absolute().resolve():
        raise ConfigurationError(
            "--record names the --out folder; give a folder of its own (e.g. --out's bags/)"
        )
    require_ros()  # the extra, before any episode plays
    return _RecordPlan(folder, episodes, image_format or "raw")


def _with_recording(
    batches: Sequence[Any], labels: Sequence[str], plan: _RecordPlan | None
) -> list[Any]:
    """``batches``, the first ``plan.episodes`` of each (label, cell) naming their bag folders.

    Raises:
        ConfigurationError: A name taken by something other than a bag.
    """
    from lapctl.runtime.bag import is_bag

    if plan is None:
        return list(batches)
    played: dict[tuple[str, Any], int] = {}  # episodes of each column's cell so far
    out = []
    for batch, label in zip(batches, labels, strict=True):
        start = played.get((label, batch.cell), 0)
        played[(label, batch.cell)] = start + len(batch.seeds)
        cell = batch.cell
        names = [
            bag_name(label, cell.task, cell.scenario, cell.trajectory, s)
            for s in batch.seeds[: max(0, plan.episodes_per_cell - start)]
        ]
        for name in names:
            if os.path.lexists(plan.folder / name) and not is_bag(plan.folder / name):
                raise ConfigurationError(
                    f"--record: {plan.folder / name} exists and is not a bag; move it, or "
                    "record elsewhere"
                )
        out.append(
            dataclasses.replace(
                batch,
                record=tuple(str(plan.folder / n) for n in names),
                record_format=plan.image_format,
            )
        )
    return out


def _record_meta(plan: _RecordPlan | None) -> dict[str, Any]:
    return (
        {} if plan is None else {"record": {**dataclasses.asdict(plan), "folder": str(plan.folder)}}
    )


# ---------------------------------------------------------------- the run's driver


@contextlib.contextmanager
def _records(out: Path, journal: Any) -> Iterator[None]:
    """Write the records in the block; the journal ends with it, or stays to resume from.

    Raises:
        OutputError: A record that cannot be written (the journal is kept).
    """
    try:
        yield
    except OSError as exc:
        journal.close()
        raise OutputError(
            f"cannot write the records in {out}: {os_error_text(exc)}; every batch played is "
            f"kept in {journal.path}: make room (or fix the permission) and run the same "
            "command with --resume to write them"
        ) from exc
    except BaseException:
        journal.close()
        raise
    journal.finish()


def _lost_batches(lost: Sequence[int], batches: Sequence[Any]) -> str:
    """The batches a killed worker took with it, by journal index and cell."""
    if not lost:
        return "the batches in flight are lost"
    parts = []
    for i in lost:
        n = len(batches[i].seeds)
        parts.append(f"{i} ({batches[i].cell.key}, {n} episode{'s' if n != 1 else ''})")
    if len(lost) == 1:
        return f"batch {parts[0]} is lost"
    return f"batches {', '.join(parts)} are lost"


@contextlib.contextmanager
def _record_folder(plan: _RecordPlan | None, episodes: int) -> Iterator[None]:
    """Make ``--record``'s folder (when an episode is to be recorded) and lock it in the block."""
    if plan is None or episodes == 0:
        yield
        return
    with locked_folder(check_out_dir(plan.folder, "--record")):
        yield


def _run_journaled(
    args: argparse.Namespace, plan: _Plan
) -> tuple[Path, dict[Any, list[Any]], Any, dict[str, Any]]:
    """Play ``plan``'s batches journalled in ``--out``, skipping those a ``--resume`` finds done.

    Returns the output folder, the episodes of each ``(label, cell)``, the journal
    (still open and locked: write the records, then ``finish()``) and its
    :meth:`~lapctl.evaluation.journal.RunJournal.record_meta`.
    """
    batches = plan.batches
    out = check_out_dir(args.out, "--out")
    segment = {"commit": git_commit(), "command": command_line(args), "machine": machine_info()}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ResumeCommitWarning)
        try:
            journal = RunJournal.open(
                out, plan.journal, plan.keys, resume=args.resume, segment=segment
            )
        except UnfinishedRunError as exc:
            raise ConfigurationError(
                f"{exc.path.parent} holds an unfinished run ({exc.saved} of its batches are in "
                f"{exc.path.name}): pass --resume to continue it, or remove {exc.path} to start "
                "over"
            ) from None
        except NothingToResumeError as exc:
            raise ConfigurationError(f"{exc}; drop --resume to run it again") from None
    for w in caught:
        if issubclass(w.category, ResumeCommitWarning):
            print(f"warning: {w.message}", file=sys.stderr)
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    if args.resume and not journal.done:
        print(f"note: no saved batch in {out}; --resume starts the run", file=sys.stderr)
    per_batch = [journal.done.get(i, []) for i in range(len(batches))]
    todo = [i for i in range(len(batches)) if i not in journal.done]
    total = sum(len(b.seeds) for b in batches)
    ahead = total - sum(len(batches[i].seeds) for i in todo)
    if journal.done:
        print(
            f"resuming: {len(journal.done)} of {len(batches)} batches ({ahead} of {total} "
            f"episodes) are in {journal.path}",
            file=sys.stderr,
        )

    saved = [len(journal.done)]
    plan_record: _RecordPlan | None = args.record_plan
    to_record = sum(len(batches[i].record) for i in todo)

    def finished(k: int, results: list[Any]) -> None:
        journal.record(todo[k], results)
        per_batch[todo[k]] = results
        saved[0] += 1

    try:
        if todo:
            held = _record_folder(plan_record, to_record)
            with (
                held,
                tqdm(
                    total=total,
                    initial=ahead,
                    unit="ep",
                    desc=plan.name,
                    disable=args.quiet,
                    file=sys.stderr,
                ) as bar,
            ):
                run_cells(
                    [dataclasses.replace(batches[i], index=k) for k, i in enumerate(todo)],
                    backend=args.backend,
                    workers=args.workers,
                    address=args.address,
                    progress=bar.update,
                    on_batch=finished,
                    connect_timeout=_check_connect_timeout(args),
                )
        if plan_record is not None:
            skipped = sum(len(b.record) for b in batches) - to_record
            print(
                f"recorded {to_record} episode{'s' if to_record != 1 else ''} as bags in "
                f"{plan_record.folder}/"
                + (f"; {skipped} in batches journalled before are not played again" if skipped else ""),
                file=sys.stderr,
            )  # fmt: skip
    except KeyboardInterrupt:
        print(
            f"interrupted: the finished batches are kept in {journal.path}; run the same "
            "command with --resume to play the rest",
            file=sys.stderr,
        )
        journal.close()
        raise
    except WorkerLostError as exc:
        journal.close()
        lost = [todo[k] for k in exc.indices if 0 <= k < len(todo)]  # journal indices
        raise WorkerLostError(
            "a worker process was killed (by a signal, e.g. the out-of-memory killer): "
            f"{_lost_batches(lost, batches)}; the {saved[0]} of {len(batches)} batches "
            f"finished are kept in {journal.path}: run the same command with --resume to "
            "play the rest",
            lost,
        ) from None
    except BaseException:
        journal.close()
        raise
    grouped: dict[Any, list[Any]] = {}
    for label, batch, results in zip(plan.labels, batches, per_batch, strict=True):
        grouped.setdefault((label, batch.cell), []).extend(results)
    return out, grouped, journal, journal.record_meta()
