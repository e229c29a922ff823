"""The DQN policy in float32 and in bfloat16: success, agreement and time per frame.

``DQNPolicy(precision="bf16")`` runs the five convolutions on bfloat16 copies
of the weights (the heads stay float32). This script measures what that
changes, in one run on real episodes:

* **success** of each precision over the same fresh-seed recovery episodes
  (the seeds ``lapctl eval`` uses: ``episode_seeds(--seed, cell, n)``, so the
  float32 figures are those of ``lapctl eval MODEL --episodes n`` with the
  same seed);
* **agreement**: on every frame the bfloat16 policy meets, the action the
  float32 network would choose under the same blocked set;
* **time per frame** on one core (torch threads = 1): the median of
  ``DQNPolicy.act`` over frames collected from those episodes, without and
  with ``info["q"]`` (the blocked-action mask and loop avoidance), the two
  precisions interleaved frame by frame so that machine load hits both alike.

Usage::

    .venv/bin/python benchmarks/dqn_precision.py --episodes 1000

writes ``benchmarks/results/dqn_precision.{json,md}``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from suite_common import command_line, git_commit, machine, main_guard  # noqa: E402

from lapctl.errors import ConfigurationError  # noqa: E402
from lapctl.evaluation.cells import Cell, episode_seeds  # noqa: E402
from lapctl.evaluation.episode import run_episode  # noqa: E402
from lapctl.evaluation.report import atomic_write_text  # noqa: E402
from lapctl.evaluation.runner import make_env  # noqa: E402
from lapctl.evaluation.statistics import wilson_interval  # noqa: E402
from lapctl.policies.dqn.policy import DEFAULT_MODEL_PATH, DQNPolicy  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
PRECISIONS = ("fp32", "bf16")


class _Shadowed:
    """Plays ``policy``; on each frame also asks ``other`` under the same blocked set."""

    def __init__(self, policy: DQNPolicy, other: DQNPolicy, keep: list[Any], keep_max: int):
        self.policy, self.other = policy, other
        self.steps = self.agree = 0
        self.keep, self.keep_max = keep, keep_max

    def reset(self, seed: int | None = None) -> None:
        self.policy.reset(seed)

    def act(self, observation: np.ndarray, info: dict[str, Any]) -> int:
        action = self.policy.act(observation, info)
        d = self.policy.last_decision
        assert d is not None
        self.steps += 1
        self.agree += int(self.other.decide(observation, d.blocked).action == action)
        if len(self.keep) < self.keep_max:
            self.keep.append((observation.copy(), np.array(info["q"], dtype=float)))
        return action


def _time_acts(policies: dict[str, DQNPolicy], frames: list[Any], rounds: int) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for rules in (False, True):
        times: dict[str, list[float]] = {p: [] for p in policies}
        for r in range(rounds + 1):
            for frame, q in frames:
                info = {"q": q} if rules else {}
                for name, pol in policies.items():
                    pol.reset()
                    t = time.perf_counter()
                    pol.act(frame, info)
                    dt = time.perf_counter() - t
                    if r:  # the first round warms up
                        times[name].append(dt)
        for name, ts in times.items():
            ms = np.array(ts) * 1e3
            stats = {
                "median_ms": float(np.median(ms)),
                "p90_ms": float(np.percentile(ms, 90)),
                "n": len(ts),
            }
            out.setdefault(name, {})["with_rules" if rules else "plain"] = stats
    return out


def run(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default=str(DEFAULT_MODEL_PATH), help="default: the shipped model")
    p.add_argument("--scenarios", default="A,B,C")
    p.add_argument("--episodes", type=int, default=1000, help="recovery episodes per scenario")
    p.add_argument("--seed", type=int, default=12345, help="as lapctl eval's default")
    p.add_argument("--timing-frames", type=int, default=300, help="frames timed per precision")
    p.add_argument("--timing-rounds", type=int, default=3, help="passes over the timed frames")
    p.add_argument("--out", default=str(RESULTS / "dqn_precision"), help="path stem")
    args = p.parse_args(argv)
    if args.episodes < 1 or args.timing_frames < 1 or args.timing_rounds < 1:
        raise ConfigurationError("--episodes, --timing-frames and --timing-rounds must be >= 1")
    scenarios = [s.strip() for s in args.scenarios.split(",") if s.strip()]
    torch.set_num_threads(1)
    policies = {prec: DQNPolicy(args.model, num_threads=1, precision=prec) for prec in PRECISIONS}
    t_start = time.perf_counter()
    cells: list[dict[str, Any]] = []
    kept: list[Any] = []
    for scen in scenarios:
        seeds = episode_seeds(args.seed, Cell("dqn", "recover", scen), args.episodes)
        env = make_env("recover", scen, "discrete", policies["fp32"].network.image_size)
        try:
            for prec in PRECISIONS:
                other = policies["fp32" if prec == "bf16" else "bf16"]
                shadow = _Shadowed(policies[prec], other, kept, args.timing_frames)
                wins = 0
                steps: list[int] = []
                for i, s in enumerate(seeds):
                    res = run_episode(env, shadow, s, "recover")
                    wins += int(res.success)
                    steps.append(res.steps)
                    if (i + 1) % 200 == 0:
                        print(
                            f"  {scen} {prec}: {i + 1}/{len(seeds)} episodes, {wins} successes",
                            flush=True,
                        )
                lo, hi = wilson_interval(wins, len(seeds))
                cells.append(
                    {
                        "scenario": scen,
                        "precision": prec,
                        "episodes": len(seeds),
                        "successes": wins,
                        "success_rate": wins / len(seeds),
                        "wilson95": [lo, hi],
                        "mean_steps": float(np.mean(steps)),
                        "frames": shadow.steps,
                        "agreement": shadow.agree / max(shadow.steps, 1),
                    }
                )
                c = cells[-1]
                print(
                    f"{scen} {prec}: {wins}/{len(seeds)} ({100 * c['success_rate']:.2f} %), "
                    f"same action as the other precision on {100 * c['agreement']:.3f} % of "
                    f"{c['frames']} frames",
                    flush=True,
                )
        finally:
            env.close()
    timing = _time_acts(policies, kept, args.timing_rounds)
    for prec, t in timing.items():
        print(
            f"act ({prec}): {t['plain']['median_ms']:.3f} ms median, "
            f"{t['with_rules']['median_ms']:.3f} ms with the rules"
        )
    record = {
        "command": command_line(),
        "commit": git_commit(),
        "machine": {**machine(), "torch": torch.__version__, "torch_threads": 1},
        "model": str(args.model),
        "seed": args.seed,
        "wall_s": time.perf_counter() - t_start,
        "cells": cells,
        "timing": timing,
    }
    stem = Path(args.out)
    stem.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(stem.with_suffix(".json"), json.dumps(record, indent=2) + "\n")
    m = record["machine"]
    lines = [
        "# DQN policy: float32 and bfloat16",
        "",
        f"Command: `{record['command']}`",
        "",
        f"Commit: `{record['commit']}`; machine: {m['platform']}, {m['processor']}, "
        f"{m['cpu_count']} CPUs, torch {m['torch']}, 1 thread; model `{args.model}`; "
        f"wall time {record['wall_s']:.0f} s.",
        "",
        "| scenario | precision | episodes | success | 95 % Wilson CI | mean steps | same action as the other |",
        "|---|---|---:|---:|---|---:|---:|",
    ]
    for c in cells:
        lo, hi = c["wilson95"]
        lines.append(
            f"| {c['scenario']} | {c['precision']} | {c['episodes']} | "
            f"{100 * c['success_rate']:.2f} % | [{100 * lo:.2f}, {100 * hi:.2f}] | "
            f"{c['mean_steps']:.1f} | {100 * c['agreement']:.3f} % of {c['frames']} |"
        )
    lines += [
        "",
        f"Time per frame, `DQNPolicy.act`, one core, median over {len(kept)} frames of these "
        f"episodes x {args.timing_rounds} rounds, the precisions interleaved:",
        "",
        "| precision | act (ms) | p90 (ms) | act with the rules (ms) | p90 (ms) |",
        "|---|---:|---:|---:|---:|",
    ]
    for prec, t in timing.items():
        lines.append(
            f"| {prec} | {t['plain']['median_ms']:.3f} | {t['plain']['p90_ms']:.3f} | "
            f"{t['with_rules']['median_ms']:.3f} | {t['with_rules']['p90_ms']:.3f} |"
        )
    atomic_write_text(stem.with_suffix(".md"), "\n".join(lines) + "\n")
    print(f"wrote {stem.with_suffix('.md')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main_guard(run, None))
