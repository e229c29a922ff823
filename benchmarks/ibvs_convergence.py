"""How precisely IBVS settles: final centring and size error at 512 px.

The recovery episodes normally end as soon as the marker enters the tolerance
box; here they go on (``terminate_on_success=False``) for ``--steps`` steps,
and the error at the last step is recorded. Ground truth is the env's
``info["features"]`` at the same resolution.

Usage::

    .venv/bin/python benchmarks/ibvs_convergence.py [--episodes 20] [--steps 40] [--image-size 512]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
from _common import md_table, page_head, provenance, write_record

import lapctl  # noqa: F401
from lapctl.evaluation.cells import Cell, episode_seeds
from lapctl.evaluation.controllers import build_controller
from lapctl.evaluation.episode import run_episode


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--image-size", type=int, default=512)
    ap.add_argument("--controllers", default="ibvs,ibvs-oracle")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="benchmarks/results/ibvs_convergence")
    args = ap.parse_args()
    rows = []
    for name in args.controllers.split(","):
        for scenario in "ABC":
            policy, mode = build_controller(name, "recover", scenario)
            env = gym.make(
                "lapctl/LapRecover-v0",
                scenario=scenario,
                action_mode=mode,
                image_size=args.image_size,
                max_steps=args.steps,
                terminate_on_success=False,
            )
            seeds = episode_seeds(args.seed, Cell(name, "recover", scenario), args.episodes)
            res = [run_episode(env, policy, s, "recover") for s in seeds]
            env.close()
            c = np.array([r.center_error_px for r in res])
            e = np.array([r.size_error for r in res])
            rows.append(
                {
                    "controller": name,
                    "scenario": scenario,
                    "episodes": len(res),
                    "in_tolerance_at_end": int(sum(r.success for r in res)),
                    "final_center_error_px_median": float(np.median(c)),
                    "final_center_error_px_p90": float(np.percentile(c, 90)),
                    "final_size_error_rel_median_pct": float(np.median(e) / 0.15 * 100),
                    "max_rcm_error_m": float(max(r.max_rcm_error_m for r in res)),
                    "limit_violations": int(sum(r.limit_violations for r in res)),
                }
            )
            print(rows[-1], flush=True)
    meta = {
        **provenance(),
        "date": time.strftime("%Y-%m-%d"),
        "image_size": args.image_size,
        "steps": args.steps,
    }
    table = md_table(
        "controller | scen. | n | in tol. at end | final centre err px (median / p90) "
        "| size err % (median) | RCM max m | limit viol.",
        (
            f"{r['controller']} | {r['scenario']} | {r['episodes']} | {r['in_tolerance_at_end']} | "
            f"{r['final_center_error_px_median']:.2f} / {r['final_center_error_px_p90']:.2f} | "
            f"{r['final_size_error_rel_median_pct']:.2f} | {r['max_rcm_error_m']:.1e} | "
            f"{r['limit_violations']}"
            for r in rows
        ),
    )
    page = page_head(f"IBVS convergence at {args.image_size} px", meta, meta["date"])
    write_record(Path(args.out) / "ibvs_convergence", {"meta": meta, "rows": rows}, page + table)


if __name__ == "__main__":
    main()
