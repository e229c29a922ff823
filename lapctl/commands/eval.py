"""``lapctl eval MODEL``: evaluate a trained DQN model on fresh-seed episodes.

A shortcut for ``lapctl bench --controllers dqn --dqn-model MODEL`` with the
recovery task and more episodes by default; it prints the table and writes the
same files as ``bench`` to ``--out``. The model plays the arm and scope it was
trained on (its config's ``arm`` and ``scope_angle_deg``: ``--arms`` and
``--scope-angles`` of ``bench``) with its instruments and focus.
"""

from __future__ import annotations

import argparse
import os
from typing import Any

from lapctl._validation import check_seed

__all__ = ["add_parser", "run"]


def add_parser(sub: Any) -> None:
    """Add the ``eval`` sub-command."""
    from lapctl.policies.dqn.config import PRECISIONS
    from lapctl.policies.dqn.export import RUNTIMES

    p = sub.add_parser(
        "eval", help="evaluate a trained DQN model", description=__doc__.splitlines()[0]
    )
    p.add_argument(
        "model", help="a .safetensors model or a training checkpoint from `lapctl train`"
    )
    p.add_argument("--tasks", default="recover", help="recover, track (default recover)")
    p.add_argument("--scenarios", default="A,B,C", help="default A,B,C")
    p.add_argument("--trajectories", default="random,line,curve", help="default random,line,curve")
    p.add_argument(
        "--episodes", type=int, default=200, help="episodes per recovery cell (default 200)"
    )
    p.add_argument(
        "--track-episodes",
        type=int,
        default=None,
        help="episodes per tracking cell (default: --episodes // 5, at least 1)",
    )
    p.add_argument(
        "--seed", type=int, default=12345, help="seed of the fresh episodes (default 12345)"
    )
    p.add_argument(
        "--workers",
        type=int,
        default=os.cpu_count() or 1,
        help="parallel episodes (default: the CPUs)",
    )
    p.add_argument("--backend", choices=["local", "ray"], default="local", help="default local")
    p.add_argument(
        "--precision",
        choices=list(PRECISIONS),
        default="fp32",
        help="the convolutions in float32 (default) or bfloat16 (DQNController's precision)",
    )
    p.add_argument(
        "--runtime",
        choices=list(RUNTIMES),
        default="torch",
        help="what runs the network: torch (default) or ONNX Runtime (float32; "
        "DQNController's runtime)",
    )
    p.add_argument(
        "--randomize",
        action="store_true",
        help="scenario D's appearance randomisation (bench's --randomize; needs --scenarios D)",
    )
    p.add_argument(
        "--randomize-edges",
        action="store_true",
        help="--randomize at the ranges' edges (bench's --randomize-edges)",
    )
    p.add_argument("--out", default="eval-out", help="results folder (default eval-out)")
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the unfinished evaluation in --out: only the missing batches play",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the evaluation through ``lapctl bench``."""
    from lapctl.commands import bench
    from lapctl.commands._options import check_model_file, names
    from lapctl.evaluation.controllers import dqn_image_size, dqn_model_hardware
    from lapctl.task import ENV_OPTION_DEFAULTS

    check_seed(args.seed, "--seed", allow_none=False)  # (bench checks it too; before the model)
    check_model_file(args.model, f"model {args.model!r}")
    parser = argparse.ArgumentParser(prog="lapctl")
    bench.add_parser(parser.add_subparsers())
    bench_args = parser.parse_args(["bench"])  # bench's defaults, then this command's settings
    vars(bench_args).update(
        controllers=["dqn"], tasks=names(args.tasks), scenarios=names(args.scenarios),
        trajectories=names(args.trajectories), episodes=args.episodes, track_episodes=args.track_episodes,
        seed=args.seed, backend=args.backend, workers=args.workers, image_size=dqn_image_size(args.model),
        dqn_model=args.model, out=args.out, quiet=args.quiet, dqn_precision=args.precision,
        dqn_runtime=args.runtime, resume=args.resume, argv=getattr(args, "argv", None),
        randomize=args.randomize, randomize_edges=args.randomize_edges,
    )  # fmt: skip
    trained = dqn_model_hardware(args.model)  # the arm, scope and instruments it was trained on
    if any(trained[k] != ENV_OPTION_DEFAULTS[k] for k in ("arm", "scope_angle_deg")):
        bench_args.arms = [trained["arm"]]
        bench_args.scope_angles = [str(trained["scope_angle_deg"])]
    bench_args.instruments, bench_args.focus = trained["instruments"], trained["focus"]
    return bench.run(bench_args)
