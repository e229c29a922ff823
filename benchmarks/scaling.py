"""Scaling of the evaluation runner: the same small bench on 1 and 2 workers, local and Ray.

One fixed bench (default: ``ibvs-oracle`` and ``random``, recovery in
scenario A, 24 episodes each, 4 episodes per batch, so 12 batches) is run
four times in one process, one after the other:

``local-1``
    ``--workers 1``: the batches in this process, one after the other.
``local-2``
    ``--workers 2``: a spawn process pool of two.
``ray-1`` / ``ray-2``
    A local Ray started with ``num_cpus=1`` / ``2``, one Ray task per batch.
    The start of Ray (``ray.init``) is timed apart from the run (which
    includes starting Ray's worker processes), and both are reported.

Reported: the wall time of each, and the speed-ups as ratios of times
measured in this one run (``local-1 / local-2``, ``ray-1 / ray-2``, and Ray
against the pool at two workers), never absolute claims. It also checks that
all four produce the same episodes (the same seed gives the same results on
either back-end). With ``--repeats N`` each configuration runs N times and
the fastest is used for the ratios (all times are recorded).

Usage::

    .venv/bin/python benchmarks/scaling.py
    .venv/bin/python benchmarks/scaling.py --episodes 48 --repeats 3

Writes ``scaling.json`` and ``scaling.md`` to ``benchmarks/results/scaling/``
(or ``--out``), with the command, the commit and the machine. Timings on a
machine that runs other work at the same time are not comparable; record the
load with the numbers (``os.getloadavg`` is stored).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Sequence
from typing import Any

from _common import RESULTS, main_guard, md_table, names, page_head, provenance, write_record

from lapctl.errors import ConfigurationError, MissingDependencyError
from lapctl.evaluation.cells import make_cells
from lapctl.evaluation.report import check_out_dir
from lapctl.evaluation.runner import make_batches, run_cells

NAME = "scaling"


def _fingerprint(per_batch: Sequence[Sequence[Any]]) -> list[tuple[Any, ...]]:
    """What must agree between back-ends (no timings)."""
    return [
        (r.seed, r.success, r.steps, round(r.center_error_px, 9), round(r.size_error, 9))
        for results in per_batch
        for r in results
    ]


def _time_local(batches: Sequence[Any], workers: int) -> dict[str, Any]:
    t0 = time.perf_counter()
    per_batch = run_cells(batches, backend="local", workers=workers)
    total = time.perf_counter() - t0
    return {"total_s": total, "run_s": total, "startup_s": 0.0, "results": per_batch}


def _time_ray(batches: Sequence[Any], cpus: int) -> dict[str, Any]:
    import ray

    if ray.is_initialized():
        raise ConfigurationError("Ray is already running in this process; cannot size it")
    t0 = time.perf_counter()
    ray.init(num_cpus=cpus, include_dashboard=False, log_to_driver=False)
    try:
        t1 = time.perf_counter()
        per_batch = run_cells(batches, backend="ray", workers=cpus)  # uses the running Ray
        t2 = time.perf_counter()
    finally:
        ray.shutdown()
    return {"total_s": t2 - t0, "run_s": t2 - t1, "startup_s": t1 - t0, "results": per_batch}


def run(argv: Sequence[str] | None = None) -> int:
    """Parse the arguments, time the four configurations and write the records."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--controllers", type=names, default=["ibvs-oracle", "random"])
    p.add_argument("--scenario", default="A", help="recovery scenario (default A)")
    p.add_argument("--episodes", type=int, default=24, help="episodes per controller (default 24)")
    p.add_argument("--batch-size", type=int, default=4, help="episodes per task (default 4)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--image-size", type=int, default=128)
    p.add_argument("--repeats", type=int, default=1, help="runs of each configuration")
    p.add_argument("--out", default=str(RESULTS / NAME), help=f"default results/{NAME}")
    args = p.parse_args(argv)
    for flag, v in (
        ("--episodes", args.episodes),
        ("--batch-size", args.batch_size),
        ("--repeats", args.repeats),
    ):
        if v < 1:
            raise ConfigurationError(f"{flag} must be >= 1, got {v}")
    try:
        import ray  # noqa: F401
    except ImportError as exc:
        raise MissingDependencyError("ray", "ray") from exc
    out = check_out_dir(args.out)
    cells = make_cells(args.controllers, ["recover"], [args.scenario], [])
    batches = make_batches(
        cells, lambda c: args.episodes, args.seed, args.batch_size, None, args.image_size
    )
    configs: list[tuple[str, Any]] = [
        ("local-1", lambda: _time_local(batches, 1)),
        ("local-2", lambda: _time_local(batches, 2)),
        ("ray-1", lambda: _time_ray(batches, 1)),
        ("ray-2", lambda: _time_ray(batches, 2)),
    ]
    load_before = os.getloadavg()
    timings: dict[str, dict[str, Any]] = {}
    reference = None
    identical = True
    for name, fn in configs:
        runs = []
        for _ in range(args.repeats):
            r = fn()
            fp = _fingerprint(r.pop("results"))
            reference = fp if reference is None else reference
            identical &= fp == reference
            runs.append({k: round(v, 4) for k, v in r.items()})
            print(f"{name}: {r['total_s']:.2f} s", file=sys.stderr)
        best = min(runs, key=lambda x: x["total_s"])
        timings[name] = {"best": best, "runs": runs}
    ratios = {
        f"{a} / {b} ({what})": round(timings[a]["best"][key] / timings[b]["best"][key], 3)
        for a, b, key, what in (
            ("local-1", "local-2", "total_s", "total"),
            ("ray-1", "ray-2", "total_s", "total"),
            ("ray-1", "ray-2", "run_s", "run, without ray.init"),
            ("local-2", "ray-2", "total_s", "total"),
        )
    }
    record: dict[str, Any] = {
        **provenance(),
        "load_average_before": [round(v, 2) for v in load_before],
        "load_average_after": [round(v, 2) for v in os.getloadavg()],
        "bench": {
            "controllers": args.controllers,
            "task": "recover",
            "scenario": args.scenario,
            "episodes_per_controller": args.episodes,
            "batch_size": args.batch_size,
            "batches": len(batches),
            "seed": args.seed,
            "image_size": args.image_size,
            "repeats": args.repeats,
        },
        "timings_s": timings,
        "speedups": ratios,
        "identical_results": identical,
    }
    table = md_table(
        "configuration | total s | ray.init s | run s",
        (
            f"{name} | {t['best']['total_s']:.2f} | {t['best']['startup_s']:.2f} | "
            f"{t['best']['run_s']:.2f}"
            for name, t in timings.items()
        ),
    )
    table += "\n" + md_table("ratio | value", (f"{k} | {v:.2f}" for k, v in ratios.items()))
    load = f"{record['load_average_before']} / {record['load_average_after']}"
    page = page_head(NAME, record, f"load average before/after: {load}") + (
        f"Bench: {', '.join(args.controllers)}, recover {args.scenario}, {args.episodes} "
        f"episodes each, {len(batches)} batches. Same episodes on every configuration: "
        f"{identical}.\n\n{table}"
    )
    write_record(out / NAME, record, page, echo=False)
    print(table)
    print(f"same episodes on every configuration: {identical}; results in {out}/")
    return 0 if identical else 1


if __name__ == "__main__":
    sys.exit(main_guard(run, None))
