"""``lapctl bench``: compare controllers on the benchmark cells and write the results.

``lapctl bench --suite scenarios|table2`` runs one of the paper's tables
(:mod:`lapctl.evaluation.suite`) and writes ``suite.json`` and ``suite.md``
beside the usual files. Every finished batch is journalled
(:class:`lapctl.evaluation.journal.RunJournal`), so a run that was cut off
continues with ``--resume``.

``--record DIR`` also writes recorded episodes as ROS 2 bags
(:func:`lapctl.runtime.recording.record_episode`): the first episode of every
cell, or the first N (``--record-episodes N``), each a rosbag2 folder under
DIR named ``CONTROLLER_TASK_SCENARIO[_TRAJECTORY]_seedSEED``, written whole
by the worker that plays it; the results are unchanged. DIR is checked before
anything runs; a bag of the same name in it is replaced, and ``--resume``
does not record again the batches it does not play again (see
:doc:`/concepts/robot`).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import os
import shlex
import sys
import warnings
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from lapctl._provenance import git_commit, machine_info
from lapctl._signals import os_error_text
from lapctl._validation import check_seed
from lapctl.errors import ConfigurationError, OutputError
from lapctl.evaluation.backends import DEFAULT_CONNECT_TIMEOUT_S, WorkerLostError, probe_cluster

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


def _names(value: str) -> list[str]:
    return [v for v in value.replace(",", " ").split() if v]


def parse_dqn_models(value: str) -> dict[str, str]:
    """Parse ``--dqn-models paper=PATH,improved=PATH`` into ``{"paper": PATH, ...}``.

    >>> parse_dqn_models("paper=a.safetensors, improved=b.safetensors")
    {'paper': 'a.safetensors', 'improved': 'b.safetensors'}

    Raises:
        ConfigurationError: For a part that is not ``NAME=PATH``, a name given
            twice, or no model at all.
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
    from lapctl.evaluation.cells import SCENARIOS, TASKS, TRAJECTORIES
    from lapctl.evaluation.controllers import CONTROLLERS, DEFAULT_CONTROLLERS
    from lapctl.evaluation.suite import SUITES
    from lapctl.policies.dqn.export import RUNTIMES
    from lapctl.task import BENCH_SCENARIOS

    p = sub.add_parser(
        "bench",
        help="compare controllers on the benchmark cells",
        description=(
            "Play every cell (controller x task x scenario x trajectory) and write "
            "results.json, results.csv, results.md and plots to --out; --suite runs one of "
            "the paper's tables."
        ),
    )
    p.add_argument(
        "--suite",
        choices=list(SUITES),
        default=None,
        help="the paper's scenario table (recovery in A, B, C) or its Table 2 (tracking per "
        "trajectory): every controller that runs the task, labelled DQN columns, and "
        "suite.json / suite.md",
    )
    p.add_argument(
        "--controllers",
        type=_names,
        default=None,
        help=f"comma-separated, from: {', '.join(CONTROLLERS)} (default: "
        f"{','.join(DEFAULT_CONTROLLERS)}; with --suite: every one that runs the task, and "
        "dqn-fine-tuned with --dqn-fine-tuned)",
    )
    p.add_argument(
        "--tasks",
        type=_names,
        default=None,
        help=f"{', '.join(TASKS)} (default: both; --suite sets the task)",
    )
    p.add_argument(
        "--scenarios",
        type=_names,
        default=list(BENCH_SCENARIOS),
        help=f"from {', '.join(SCENARIOS)} (default: {','.join(BENCH_SCENARIOS)})",
    )
    p.add_argument(
        "--trajectories",
        type=_names,
        default=None,
        help=f"{', '.join(TRAJECTORIES)} (default: all)",
    )
    p.add_argument(
        "--episodes",
        type=int,
        default=None,
        help=f"episodes per recovery cell (default {DEFAULT_RECOVER_EPISODES}; --full: {FULL_RECOVER_EPISODES})",
    )
    p.add_argument(
        "--track-episodes",
        type=int,
        default=None,
        help=f"episodes per tracking cell (default: episodes/5, at least 1; --full: {FULL_TRACK_EPISODES})",
    )
    p.add_argument(
        "--full",
        action="store_true",
        help="the paper's counts (5000 recovery, 500 tracking episodes per cell)",
    )
    p.add_argument("--seed", type=int, default=0, help="one seed for every episode (default 0)")
    p.add_argument(
        "--backend", choices=["local", "ray"], default="local", help="local process pool or Ray"
    )
    p.add_argument(
        "--workers",
        type=int,
        default=os.cpu_count() or 1,
        help="worker processes (default: CPU count)",
    )
    p.add_argument(
        "--address", default=None, help="address of a running Ray cluster (--backend ray)"
    )
    p.add_argument(
        "--connect-timeout",
        type=float,
        default=None,
        metavar="SECONDS",
        help=f"--address: give up joining the cluster after about this long (default "
        f"{DEFAULT_CONNECT_TIMEOUT_S:g})",
    )
    p.add_argument(
        "--batch-size", type=int, default=10, help="episodes per task sent to a worker (default 10)"
    )
    p.add_argument(
        "--image-size", type=int, default=128, help="observation size in px (default 128)"
    )
    p.add_argument(
        "--dqn-model",
        default=None,
        metavar="PATH | A=PATH,B=PATH,C=PATH",
        help="DQN checkpoint instead of the shipped model, or one per scenario (models "
        "fine-tuned on one scenario each)",
    )
    p.add_argument(
        "--dqn-models",
        default=None,
        metavar="NAME=PATH,...",
        help="--suite: several DQN checkpoints side by side, labelled dqn-NAME, e.g. "
        "paper=A.safetensors,improved=B.safetensors",
    )
    p.add_argument(
        "--dqn-fine-tuned",
        action="store_true",
        help="run each scenario's shipped fine-tuned DQN where there is one (A, B, C), else the "
        "shipped model; not with --dqn-model. With --suite: as the extra column "
        "dqn-fine-tuned (--controllers dqn-fine-tuned: that column alone)",
    )
    p.add_argument(
        "--dqn-precision",
        choices=["fp32", "bf16"],
        default="fp32",
        help="the DQN's convolutions in float32 (default) or bfloat16 (faster on CPUs with "
        "AVX-512 BF16 / AMX; see the docs' The learned controller)",
    )
    p.add_argument(
        "--dqn-runtime",
        choices=list(RUNTIMES),
        default="torch",
        help="what runs the DQN's network: torch (default) or ONNX Runtime (float32; needs "
        "pip install 'lapctl[onnx]')",
    )
    p.add_argument("--out", default="bench-out", help="output folder (default: bench-out)")
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the unfinished run in --out (its partial.jsonl): only the missing "
        "batches play",
    )
    p.add_argument(
        "--record",
        default=None,
        metavar="DIR",
        help="also write recorded episodes as ROS 2 bags (rosbag2, MCAP storage), one folder "
        "each under DIR, named CONTROLLER_TASK_SCENARIO[_TRAJECTORY]_seedSEED: the first "
        "episode of every cell (--record-episodes N: the first N); results are unchanged. "
        "Needs pip install 'lapctl[ros]'",
    )
    p.add_argument(
        "--record-episodes",
        type=int,
        default=None,
        metavar="N",
        help="--record: the first N episodes of every cell (default 1)",
    )
    p.add_argument(
        "--record-format",
        choices=["raw", "png"],
        default=None,
        help="--record: frames as sensor_msgs/Image rgb8 (raw, default) or lossless PNG "
        "CompressedImage (png: about a tenth of the size)",
    )
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def _command(args: argparse.Namespace) -> str:
    """The command line that ran, as the records store it."""
    argv = getattr(args, "argv", None)
    if argv is not None:  # from lapctl.cli.main
        return "lapctl " + shlex.join(argv)
    if sys.argv[0].endswith("lapctl"):
        return "lapctl " + shlex.join(sys.argv[1:])
    return shlex.join(sys.argv)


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
    recover_n = (
        args.episodes
        if args.episodes is not None
        else (FULL_RECOVER_EPISODES if args.full else DEFAULT_RECOVER_EPISODES)
    )
    if not 1 <= recover_n <= MAX_EPISODES:
        raise ConfigurationError(
            f"--episodes must be in [1, {MAX_EPISODES}] (episodes per cell), got {recover_n}"
        )
    track_n = (
        args.track_episodes
        if args.track_episodes is not None
        else (FULL_TRACK_EPISODES if args.full else max(1, recover_n // 5))
    )
    if not 1 <= track_n <= MAX_EPISODES:
        raise ConfigurationError(
            f"--track-episodes must be in [1, {MAX_EPISODES}] (episodes per cell), got {track_n}"
        )
    return recover_n, track_n


def _check_model_file(flag: str, name: str, path: str) -> None:
    if not Path(path).is_file():
        what = "is a folder, not a model file" if Path(path).is_dir() else "does not exist"
        raise ConfigurationError(f"{flag} {name!r} {what}")


def _check_connect_timeout(args: argparse.Namespace) -> float:
    timeout = getattr(args, "connect_timeout", None)  # (lapctl eval has no --address)
    if timeout is None:
        return DEFAULT_CONNECT_TIMEOUT_S
    if args.address is None:
        raise ConfigurationError(
            "--connect-timeout bounds joining a Ray cluster: it needs --address"
        )
    if not math.isfinite(timeout) or timeout <= 0:
        raise ConfigurationError(f"--connect-timeout must be seconds > 0, got {timeout:g}")
    return float(timeout)


def _check_image_size(size: int, flag: str = "--image-size") -> int:
    """``size`` if the envs render frames of it, else the camera's rule, named as ``flag``.

    Raises:
        ConfigurationError: Outside the rule of
            :class:`~lapctl.camera.CameraIntrinsics` (before any folder is made).
    """
    from lapctl.camera import CameraIntrinsics

    try:
        CameraIntrinsics(size, size)
    except ConfigurationError as exc:
        raise ConfigurationError(f"{flag}: {exc}") from None
    return size


def run(args: argparse.Namespace) -> int:
    """Run the benchmark (or, with ``args.suite``, a suite); returns the exit status."""
    # every argument is checked before --out is made: a refused run leaves nothing on disk
    check_seed(args.seed, "--seed", allow_none=False)  # named as the flag the user typed
    if not str(args.out).strip():
        raise ConfigurationError("--out must name a folder, got an empty name")
    if args.address is not None and args.backend != "ray":
        raise ConfigurationError("--address joins a Ray cluster: it needs --backend ray")
    timeout = _check_connect_timeout(args)
    _check_image_size(args.image_size)
    if args.backend == "ray" and args.address is not None:
        probe_cluster(args.address, timeout)  # an address that answers nothing: before --out
    if args.workers < 1:
        raise ConfigurationError(f"--workers must be >= 1, got {args.workers}")
    if args.batch_size < 1:
        raise ConfigurationError(f"--batch-size must be >= 1, got {args.batch_size}")
    args.record_plan = _check_record(args)
    if getattr(args, "suite", None) is not None:  # (lapctl eval passes no suite)
        return _run_suite(args)
    if getattr(args, "dqn_models", None) is not None:
        raise ConfigurationError(
            "--dqn-models runs DQN checkpoints side by side in a suite: it needs --suite"
        )
    return _run_bench(args)


def _run_bench(args: argparse.Namespace) -> int:
    from lapctl.evaluation.cells import TASKS, TRAJECTORIES, make_cells
    from lapctl.evaluation.controllers import (
        CONTROLLERS,
        DEFAULT_CONTROLLERS,
        dqn_image_size,
        parse_dqn_model,
        supports,
    )
    from lapctl.evaluation.journal import BatchKey, model_digests
    from lapctl.evaluation.report import markdown_table, write_results
    from lapctl.evaluation.runner import make_batches
    from lapctl.evaluation.summary import summarise
    from lapctl.policies.dqn.policy import DEFAULT_MODEL_PATH, shipped_model_path

    controllers = list(DEFAULT_CONTROLLERS if args.controllers is None else args.controllers)
    tasks = list(TASKS if args.tasks is None else args.tasks)
    trajectories = list(TRAJECTORIES if args.trajectories is None else args.trajectories)
    for c in controllers:
        if c not in CONTROLLERS:
            raise ConfigurationError(f"unknown controller {c!r}; allowed: {', '.join(CONTROLLERS)}")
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
            _check_model_file("--dqn-model", f"{scenario}={path}" if scenario else path, path)
    has_dqn = "dqn" in controllers
    if dqn_model is not None and not has_dqn:
        flag = "--dqn-fine-tuned" if args.dqn_fine_tuned else "--dqn-model"
        raise ConfigurationError(
            f"{flag} chooses the dqn controller's model, but --controllers "
            f"{','.join(controllers)} has no dqn: add dqn to --controllers, or drop {flag}"
        )
    if isinstance(dqn_model, dict) and has_dqn:
        missing = [s for s in args.scenarios if s not in dqn_model]
        if missing:
            raise ConfigurationError(
                f"--dqn-model gives no model for scenario {', '.join(missing)}; name one per "
                f"scenario run (A=PATH,B=PATH,C=PATH) or pass --scenarios "
                f"{','.join(s for s in args.scenarios if s in dqn_model) or 'A'}"
            )
    for path in per_scenario.values() if has_dqn else ():
        size = dqn_image_size(path)
        if size != args.image_size:
            raise ConfigurationError(
                f"the DQN model takes {size} px frames but --image-size is "
                f"{args.image_size}; pass --image-size {size} or another model"
            )
    # cells and batches first: bad names and seeds are refused before --out is made
    cells = [
        c
        for c in make_cells(controllers, tasks, args.scenarios, trajectories)
        if supports(c.controller, c.task)
    ]
    batches = make_batches(
        cells,
        lambda c: recover_n if c.task == "recover" else track_n,
        args.seed,
        args.batch_size,
        dqn_model,
        args.image_size,
        args.dqn_precision,
        args.dqn_runtime,
    )
    batches = _with_recording(batches, [b.cell.controller for b in batches], args.record_plan)
    dqn_used = dqn_model or (str(DEFAULT_MODEL_PATH) if has_dqn else None)
    plan = {
        "run": "lapctl bench",
        "cells": [c.key for c in cells],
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
    keys = [BatchKey.of(b) for b in batches]
    out, grouped, journal, timing = _run_journaled(
        args, batches, keys, [b.cell for b in batches], plan, "lapctl bench"
    )
    summaries = [summarise(c, grouped[c], args.image_size) for c in cells]
    meta = {
        **_run_meta(args, timing),
        "recover_episodes": recover_n,
        "track_episodes": track_n,
        **_timing_meta(timing),
        "dqn_model": dqn_used,
        "dqn_precision": args.dqn_precision if has_dqn else None,
        "dqn_runtime": args.dqn_runtime if has_dqn else None,
        **_record_meta(args.record_plan),
    }
    with _records(out, journal):
        write_results(summaries, out, meta, plots=not args.no_plots)
    print(markdown_table(summaries))
    print(
        f"{sum(len(b.seeds) for b in batches)} episodes in {timing['wall_s']:.1f} s "
        f"({args.backend}, {args.workers} workers); results in {out}/"
    )
    return 0


# ---------------------------------------------------------------- the suites


def _entries(
    task: str,
    controllers: Sequence[str] | None,
    dqn_model: str | dict[str, str] | None,
    dqn_models: Mapping[str, str] | None,
    image_size: int,
    fine_tuned_scenarios: Sequence[str] | None,
) -> list[Any]:
    """A suite's columns: ``controllers`` (``None``: all that run ``task``), DQNs labelled."""
    from lapctl.evaluation.controllers import CONTROLLERS, dqn_image_size, supports
    from lapctl.evaluation.suite import Entry
    from lapctl.policies.dqn.policy import DEFAULT_MODEL_PATH

    if dqn_model is not None and dqn_models is not None:
        raise ConfigurationError("--dqn-model and --dqn-models are exclusive")
    asked = list(CONTROLLERS) if controllers is None else list(controllers)
    allowed = (*CONTROLLERS, "dqn-fine-tuned")
    for c in asked:
        if c not in allowed:
            raise ConfigurationError(f"unknown controller {c!r}; allowed: {', '.join(allowed)}")
    if "dqn-fine-tuned" in asked and fine_tuned_scenarios is None:
        raise ConfigurationError("--controllers dqn-fine-tuned needs --dqn-fine-tuned")
    if "dqn-fine-tuned" in asked and "dqn" not in asked and (dqn_model or dqn_models):
        raise ConfigurationError(
            "--dqn-model and --dqn-models choose the dqn controller's model; "
            "--controllers dqn-fine-tuned alone runs the shipped fine-tuned ones"
        )
    if "dqn" not in asked and (dqn_model or dqn_models):
        flag = "--dqn-model" if dqn_model else "--dqn-models"
        raise ConfigurationError(
            f"{flag} chooses the dqn controller's model, but --controllers "
            f"{','.join(asked)} has no dqn: add dqn to --controllers, or drop {flag}"
        )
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
                _check_model_file("--dqn-models", f"{name}={path}", path)
                entries.append(Entry(f"dqn-{name}", "dqn", str(path)))
        elif dqn_model is not None:
            for path in dqn_model.values() if isinstance(dqn_model, dict) else [dqn_model]:
                _check_model_file("--dqn-model", path, path)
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
    from lapctl.evaluation.controllers import dqn_image_size
    from lapctl.evaluation.suite import Entry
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


def _run_suite(args: argparse.Namespace) -> int:
    from lapctl._files import atomic_write_text
    from lapctl.evaluation.cells import make_cells
    from lapctl.evaluation.controllers import parse_dqn_model
    from lapctl.evaluation.journal import BatchKey, model_digests
    from lapctl.evaluation.report import write_results
    from lapctl.evaluation.runner import make_batches
    from lapctl.evaluation.suite import SUITES, suite_markdown, suite_results, suite_table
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
    recover_n, track_n = _episode_counts(args)
    episodes = recover_n if suite.task == "recover" else track_n
    entries = _entries(
        suite.task,
        args.controllers,
        None if args.dqn_model is None else parse_dqn_model(args.dqn_model),
        None if args.dqn_models is None else parse_dqn_models(args.dqn_models),
        args.image_size,
        list(args.scenarios) if args.dqn_fine_tuned else None,
    )
    groups: list[tuple[str, Any]] = []  # (label, cell) of each batch
    batches: list[Any] = []
    for entry in entries:
        cells = make_cells([entry.controller], [suite.task], list(args.scenarios), trajectories)
        for b in make_batches(
            cells,
            lambda c: episodes,
            args.seed,
            args.batch_size,
            entry.dqn_model,
            args.image_size,
            args.dqn_precision,
            args.dqn_runtime,
        ):
            groups.append((entry.label, b.cell))
            batches.append(dataclasses.replace(b, index=len(batches)))
    batches = _with_recording(batches, [label for label, _ in groups], args.record_plan)
    has_dqn = any(e.controller == "dqn" for e in entries)
    columns = [dataclasses.asdict(e) for e in entries]
    plan = {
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
    keys = [BatchKey.of(b, label) for b, (label, _) in zip(batches, groups, strict=True)]
    out, grouped, journal, timing = _run_journaled(args, batches, keys, groups, plan, suite.name)
    summaries, rows = suite_results(list(grouped), grouped, args.image_size)
    meta = {
        "suite": suite.name,
        **_run_meta(args, timing),
        "episodes_per_cell": episodes,
        "image_size": args.image_size,
        "controllers": columns,
        **_timing_meta(timing),
        **_record_meta(args.record_plan),
    }
    table = suite_table(rows)
    with _records(out, journal):
        write_results(summaries, out, meta, plots=not args.no_plots)
        atomic_write_text(
            out / "suite.json", json.dumps({"meta": meta, "rows": rows}, indent=1) + "\n"
        )
        atomic_write_text(out / "suite.md", suite_markdown(suite.name, meta, table))
    print(table)
    print(
        f"{sum(len(b.seeds) for b in batches)} episodes in {timing['wall_s']:.1f} s "
        f"({args.backend}, {args.workers} workers); {out}/"
    )
    return 0


# ---------------------------------------------------------------- recording episodes


@dataclasses.dataclass(frozen=True)
class _RecordPlan:
    """``--record DIR``: the first ``episodes`` of every cell, as bags under ``folder``."""

    folder: Path
    episodes: int
    image_format: str


def _check_record(args: argparse.Namespace) -> _RecordPlan | None:
    """``--record`` and its options, checked before anything is written (nothing is made here)."""
    from lapctl.commands._record import check_bag_folder, require_ros

    record = getattr(args, "record", None)  # (lapctl eval has no --record)
    episodes = getattr(args, "record_episodes", None)
    image_format = getattr(args, "record_format", None)
    if record is None:
        for flag, value in (("--record-episodes", episodes), ("--record-format", image_format)):
            if value is not None:
                raise ConfigurationError(
                    f"{flag} belongs to --record DIR: add --record, or drop it"
                )
        return None
    episodes = 1 if episodes is None else episodes
    if not 1 <= episodes <= MAX_EPISODES:
        raise ConfigurationError(
            f"--record-episodes must be in [1, {MAX_EPISODES}] (episodes per cell), got {episodes}"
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
        ConfigurationError: When one of those names is taken by something
            other than a bag (a bag is replaced; anything else is kept).
    """
    from lapctl.commands._record import bag_name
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
            for s in batch.seeds[: max(0, plan.episodes - start)]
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
    if plan is None:
        return {}
    return {
        "record": {
            "folder": str(plan.folder),
            "episodes_per_cell": plan.episodes,
            "image_format": plan.image_format,
        }
    }


# ---------------------------------------------------------------- the run's driver


def _run_meta(args: argparse.Namespace, timing: dict[str, Any]) -> dict[str, Any]:
    """The head of a record's meta: what ran, where, and on which back-end."""
    return {
        "command": timing["command"],
        "commit": timing["commit"],
        "machine": machine_info(),
        "seed": args.seed,
        "backend": args.backend,
        "workers": args.workers,
    }


def _timing_meta(timing: dict[str, Any]) -> dict[str, Any]:
    """The rest of the run driver's timing record (its command and commit lead the meta)."""
    return {k: v for k, v in timing.items() if k not in ("command", "commit")}


@contextlib.contextmanager
def _records(out: Path, journal: Any) -> Iterator[None]:
    """Write the records in the block; the journal ends with it, or stays to resume from.

    Raises:
        OutputError: For a record that cannot be written (no permission, a full
            disk): one line naming the path and the cause, and the journal, kept.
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
    """Make ``--record``'s folder (when an episode is to be recorded) and lock it in the block.

    Raises:
        ConfigurationError: When it cannot be made, or another run holds it.
    """
    from lapctl._files import locked_folder
    from lapctl.evaluation.report import check_out_dir

    if plan is None or episodes == 0:
        yield
        return
    with locked_folder(check_out_dir(plan.folder, "--record")):
        yield


def _run_journaled(
    args: argparse.Namespace,
    batches: Sequence[Any],
    keys: Sequence[Any],
    groups: Sequence[Any],
    plan: Mapping[str, Any],
    desc: str,
) -> tuple[Path, dict[Any, list[Any]], Any, dict[str, Any]]:
    """Play ``batches`` journalled in ``--out``, skipping those a ``--resume`` finds done.

    Returns the output folder, the episodes of each group (in the order the
    groups first appear in ``groups``, one per batch), the journal (still
    open and holding the folder's lock: write the records, then call its
    ``finish()``) and its :meth:`~lapctl.evaluation.journal.RunJournal.record_meta`.

    Raises:
        ConfigurationError: For a journal that cannot be continued (naming
            ``--resume`` where it helps).
        KeyboardInterrupt: Ctrl-C, after a line on stderr that says how to
            resume; the finished batches stay in the journal.
    """
    from tqdm import tqdm

    from lapctl.evaluation.journal import (
        NothingToResumeError,
        ResumeCommitWarning,
        RunJournal,
        UnfinishedRunError,
    )
    from lapctl.evaluation.report import check_out_dir
    from lapctl.evaluation.runner import run_cells

    out = check_out_dir(args.out, "--out")
    segment = {"commit": git_commit(), "command": _command(args), "machine": machine_info()}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ResumeCommitWarning)
        try:
            journal = RunJournal.open(out, plan, keys, resume=args.resume, segment=segment)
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
    plan_record: _RecordPlan | None = getattr(args, "record_plan", None)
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
                    desc=desc,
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
    for group, results in zip(groups, per_batch, strict=True):
        grouped.setdefault(group, []).extend(results)
    return out, grouped, journal, journal.record_meta()
