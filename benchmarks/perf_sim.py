"""Simulator and kinematics speed: env step, render, reset, Pinocchio calls.

Everything is measured in one run, so the numbers compare as ratios on this
(shared, noisy) machine. Prints a table and writes
``benchmarks/results/perf_sim.{json,md}`` with the command.

Usage::

    .venv/bin/python benchmarks/perf_sim.py [--steps 300] [--out benchmarks/results]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import lapctl  # noqa: F401
from lapctl.kinematics import CollisionModel, LaparoscopeArm


def _median_us(fn, n: int) -> float:
    ts = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts) * 1e6)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--out", default="benchmarks/results")
    args = ap.parse_args()
    rows = []
    arm = LaparoscopeArm()
    cm = CollisionModel(arm)
    rng = np.random.default_rng(0)
    qs = rng.uniform(arm.lower, arm.upper, size=(args.steps, 4))
    it = iter(np.tile(qs, (20, 1)))
    rows.append(
        (
            "kinematics",
            "camera_pose",
            "µs",
            _median_us(lambda: arm.camera_pose(next(it)), args.steps * 5),
        )
    )
    rows.append(
        (
            "kinematics",
            "camera_jacobian",
            "µs",
            _median_us(lambda: arm.camera_jacobian(next(it)), args.steps * 5),
        )
    )
    rows.append(
        (
            "kinematics",
            "rcm_error",
            "µs",
            _median_us(lambda: arm.rcm_error(next(it)), args.steps * 5),
        )
    )
    rows.append(
        (
            "kinematics",
            "coal scope_to_tissue",
            "µs",
            _median_us(lambda: cm.scope_to_tissue(next(it)), args.steps * 5),
        )
    )
    for env_id, size in (
        ("lapctl/LapRecover-v0", 128),
        ("lapctl/LapRecover-v0", 512),
        ("lapctl/LapTrack-v0", 128),
    ):
        for scenario in ("A", "B"):
            env = gym.make(env_id, scenario=scenario, image_size=size)
            env.reset(seed=0)
            env.action_space.seed(0)
            step_t, reset_t = [], []
            for _ in range(args.steps):
                a = env.action_space.sample()
                t0 = time.perf_counter()
                _, _, term, trunc, _ = env.step(a)
                step_t.append(time.perf_counter() - t0)
                if term or trunc:
                    t0 = time.perf_counter()
                    env.reset()
                    reset_t.append(time.perf_counter() - t0)
            u = env.unwrapped
            T = u.arm.camera_pose(u._q)
            render_ms = _median_us(lambda u=u, T=T: u._scene.render(T, u.render_camera), 50) / 1e3
            env.close()
            name = f"{env_id.split('/')[1]} {scenario} {size}px"
            rows.append(("env", f"{name} step", "ms", float(np.median(step_t) * 1e3)))
            rows.append(("env", f"{name} render only", "ms", render_ms))
            if reset_t:
                rows.append(("env", f"{name} reset", "ms", float(np.median(reset_t) * 1e3)))
    command = " ".join(shlex.quote(a) for a in [".venv/bin/python", *sys.argv])
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    meta = {
        "command": command,
        "machine": platform.platform(),
        "cpu_count": os.cpu_count(),
        "date": time.strftime("%Y-%m-%d"),
    }
    (out / "perf_sim.json").write_text(
        json.dumps(
            {
                "meta": meta,
                "rows": [{"group": g, "what": w, "unit": un, "median": v} for g, w, un, v in rows],
            },
            indent=1,
        )
        + "\n"
    )
    md = [
        f"# perf_sim\n\nCommand: `{command}`  \nMachine: {meta['machine']}, {meta['cpu_count']} CPUs, {meta['date']}\n",
        "| group | what | median |",
        "|---|---|---:|",
    ]
    md += [f"| {g} | {w} | {v:.2f} {un} |" for g, w, un, v in rows]
    (out / "perf_sim.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
