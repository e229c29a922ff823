"""``lapctl bench``: compare controllers on the benchmark cells and write the results."""

from __future__ import annotations

import argparse
import os
import shlex
import sys
from pathlib import Path
from typing import Any

from lapctl._provenance import machine_info
from lapctl._validation import check_seed
from lapctl.errors import ConfigurationError

__all__ = ["add_parser", "run", "FULL_RECOVER_EPISODES", "FULL_TRACK_EPISODES"]

#: The paper's count of recovery tests per scenario (``--full``).
FULL_RECOVER_EPISODES = 5000
#: The paper's count of tracking tests per trajectory per scenario (``--full``).
FULL_TRACK_EPISODES = 500
#: Recovery episodes per cell without ``--episodes`` (``make bench`` takes about 2 min on 2 cores).
DEFAULT_RECOVER_EPISODES = 20


def _names(value: str) -> list[str]:
    return [v for v in value.replace(",", " ").split() if v]


def add_parser(sub: Any) -> None:
    """Add the ``bench`` sub-command."""
    from lapctl.evaluation.cells import SCENARIOS, TASKS, TRAJECTORIES
    from lapctl.evaluation.controllers import CONTROLLERS, DEFAULT_CONTROLLERS
    from lapctl.policies.dqn.export import RUNTIMES

    p = sub.add_parser(
        "bench",
        help="compare controllers on the benchmark cells",
        description=(
            "Play every cell (controller x task x scenario x trajectory) and write "
            "results.json, results.csv, results.md and plots to --out."
        ),
    )
    p.add_argument(
        "--controllers",
        type=_names,
        default=list(DEFAULT_CONTROLLERS),
        help=f"comma-separated, from: {', '.join(CONTROLLERS)} (default: %(default)s)",
    )
    p.add_argument(
        "--tasks", type=_names, default=list(TASKS), help="recover, track (default: both)"
    )
    p.add_argument(
        "--scenarios", type=_names, default=list(SCENARIOS), help="A, B, C (default: all)"
    )
    p.add_argument(
        "--trajectories",
        type=_names,
        default=list(TRAJECTORIES),
        help="random, line, curve (default: all)",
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
        "--dqn-fine-tuned",
        action="store_true",
        help="run each scenario's shipped fine-tuned DQN where there is one (A, B, C), else the "
        "shipped model; not with --dqn-model",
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
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def _git_commit() -> str | None:
    from lapctl._provenance import git_commit

    return git_commit()


def run(args: argparse.Namespace) -> int:
    """Run the benchmark; returns the exit status."""
    from lapctl.evaluation.cells import make_cells
    from lapctl.evaluation.controllers import CONTROLLERS, parse_dqn_model, supports
    from lapctl.evaluation.journal import model_digests, run_journaled
    from lapctl.evaluation.report import check_out_dir, markdown_table, write_results
    from lapctl.evaluation.runner import make_batches
    from lapctl.evaluation.summary import summarise
    from lapctl.policies.dqn.policy import DEFAULT_MODEL_PATH

    for c in args.controllers:
        if c not in CONTROLLERS:
            raise ConfigurationError(f"unknown controller {c!r}; allowed: {', '.join(CONTROLLERS)}")
    check_seed(args.seed, "--seed", allow_none=False)  # named as the flag the user typed
    if args.address is not None and args.backend != "ray":
        raise ConfigurationError("--address joins a Ray cluster: it needs --backend ray")
    recover_n = (
        args.episodes
        if args.episodes is not None
        else (FULL_RECOVER_EPISODES if args.full else DEFAULT_RECOVER_EPISODES)
    )
    if recover_n < 1:
        raise ConfigurationError(f"--episodes must be >= 1, got {recover_n}")
    track_n = (
        args.track_episodes
        if args.track_episodes is not None
        else (FULL_TRACK_EPISODES if args.full else max(1, recover_n // 5))
    )
    if track_n < 1:
        raise ConfigurationError(f"--track-episodes must be >= 1, got {track_n}")
    if args.workers < 1:
        raise ConfigurationError(f"--workers must be >= 1, got {args.workers}")
    controllers = list(args.controllers)
    dqn_model = None if args.dqn_model is None else parse_dqn_model(args.dqn_model)
    if args.dqn_fine_tuned:
        if dqn_model is not None:
            raise ConfigurationError("--dqn-fine-tuned and --dqn-model are exclusive")
        from lapctl.policies.dqn.policy import shipped_model_path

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
        if path is not None and not Path(path).is_file():
            name = f"{scenario}={path}" if scenario else path
            what = "is a folder, not a model file" if Path(path).is_dir() else "does not exist"
            raise ConfigurationError(f"--dqn-model {name!r} {what}")
    if isinstance(dqn_model, dict) and "dqn" in controllers:
        missing = [s for s in args.scenarios if s not in dqn_model]
        if missing:
            raise ConfigurationError(
                f"--dqn-model gives no model for scenario {', '.join(missing)}; name one per "
                f"scenario run (A=PATH,B=PATH,C=PATH) or pass --scenarios "
                f"{','.join(s for s in args.scenarios if s in dqn_model) or 'A'}"
            )
    if "dqn" in controllers:
        from lapctl.evaluation.controllers import dqn_image_size

        for path in per_scenario.values():
            size = dqn_image_size(path)
            if size != args.image_size:
                raise ConfigurationError(
                    f"the DQN model takes {size} px frames but --image-size is "
                    f"{args.image_size}; pass --image-size {size} or another model"
                )
    # cells and batches first: bad names and seeds are refused before --out is made
    cells = [
        c
        for c in make_cells(controllers, args.tasks, args.scenarios, args.trajectories)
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
    out = check_out_dir(args.out)
    total = sum(len(b.seeds) for b in batches)
    commit = _git_commit()  # the code that runs, not whatever HEAD is when it ends
    command = (
        "lapctl " + " ".join(shlex.quote(a) for a in sys.argv[1:])
        if sys.argv[0].endswith("lapctl")
        else " ".join(shlex.quote(a) for a in sys.argv)
    )
    dqn_used = dqn_model or (str(DEFAULT_MODEL_PATH) if "dqn" in controllers else None)
    plan = {
        "run": "lapctl bench",
        "cells": [c.key for c in cells],
        "recover_episodes": recover_n,
        "track_episodes": track_n,
        "seed": args.seed,
        "batch_size": args.batch_size,
        "image_size": args.image_size,
        "dqn_model": dqn_used,
        "dqn_precision": args.dqn_precision if "dqn" in controllers else None,
        # only where it is not torch: journals written before the option resume as they were
        **(
            {"dqn_runtime": args.dqn_runtime}
            if "dqn" in controllers and args.dqn_runtime != "torch"
            else {}
        ),
        "dqn_model_sha256": model_digests(dqn_used) if "dqn" in controllers else {},
    }
    per_batch, journal = run_journaled(
        batches,
        out,
        plan,
        resume=args.resume,
        segment={"commit": commit, "command": command, "machine": machine_info()},
        backend=args.backend,
        workers=args.workers,
        address=args.address,
        desc="lapctl bench",
        quiet=args.quiet,
    )
    timing = journal.record_meta()  # command, commit, wall_s (and a resumed run's starts)
    wall_s = timing["wall_s"]
    by_cell: dict[Any, list[Any]] = {c: [] for c in cells}
    for b, res in zip(batches, per_batch, strict=True):
        by_cell[b.cell].extend(res)
    summaries = [summarise(c, by_cell[c], args.image_size) for c in cells]
    meta = {
        "command": timing["command"],
        "commit": timing["commit"],
        "machine": machine_info(),
        "seed": args.seed,
        "backend": args.backend,
        "workers": args.workers,
        "recover_episodes": recover_n,
        "track_episodes": track_n,
        **{k: v for k, v in timing.items() if k not in ("command", "commit")},
        "dqn_model": dqn_used,
        "dqn_precision": args.dqn_precision if "dqn" in controllers else None,
        "dqn_runtime": args.dqn_runtime if "dqn" in controllers else None,
    }
    write_results(summaries, out, meta, plots=not args.no_plots)
    journal.finish()
    print(markdown_table(summaries))
    print(
        f"{total} episodes in {wall_s:.1f} s ({args.backend}, {args.workers} workers); results in {out}/"
    )
    return 0
