"""The DQN policy in float32, in bfloat16 and on ONNX Runtime: success, agreement, time per frame.

``DQNController(precision="bf16")`` runs the network's forward under
``torch.autocast`` in bfloat16; ``DQNController(runtime="onnxruntime")`` runs
the network, float32, exported by ``torch.onnx.export`` and run by ONNX
Runtime (:mod:`lapctl.policies.dqn.export`). This script measures what each
variant (``--precisions``: ``fp32``, ``bf16``, ``onnxruntime``) changes, in one
run on real episodes:

* **success** of each precision over the same fresh-seed recovery episodes
  (the seeds ``lapctl eval`` uses: ``episode_seeds(--seed, cell, n)``, so the
  float32 figures are those of ``lapctl eval MODEL --episodes n`` with the
  same seed);
* **agreement**: on every frame one variant meets, the action the other
  (with three variants: the first other one listed) would choose under the
  same blocked set;
* **time per frame** on one core (torch threads = 1): the median of
  ``DQNController.act`` over frames collected from those episodes, without and
  with ``info["q"]`` (the blocked-action mask and loop avoidance), the
  variants interleaved frame by frame so that machine load hits all alike;
  and the median of the same call **in the episodes** themselves, between
  the env's steps (rendering and physics evict the network's weights from the
  caches, so this is the time a control loop sees).

``--precisions fp32`` measures float32 alone (no agreement column; on a CPU
that emulates bfloat16, interleaving its slow calls also slows float32's).
The record names the CPU model and whether it has native bfloat16
(:func:`lapctl.policies.dqn.agent.bf16_is_native`).

Usage::

    .venv/bin/python benchmarks/dqn_precision.py --precisions fp32,onnxruntime \
        --episodes 100 --timing-rounds 10

writes ``benchmarks/results/dqn_runtime/dqn_runtime.{json,md}`` (``--out`` is the path stem).
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np
import torch
from _common import (
    RESULTS,
    choices,
    main_guard,
    md_table,
    names,
    page_head,
    provenance,
    stats_ms,
    time_acts,
    write_record,
)

from lapctl.errors import ConfigurationError
from lapctl.evaluation.cells import Cell, episode_seeds
from lapctl.evaluation.episode import run_episode
from lapctl.evaluation.statistics import wilson_interval
from lapctl.policies.dqn.agent import bf16_is_native
from lapctl.policies.dqn.policy import DEFAULT_MODEL_PATH, DQNController
from lapctl.task import make_env

#: The variants, each with its name in the page.
VARIANTS = {"fp32": "float32", "bf16": "bfloat16", "onnxruntime": "float32 on ONNX Runtime"}


def _policy(model: str, variant: str) -> DQNController:
    """``variant``'s policy on one thread: a torch precision, or float32 on another runtime."""
    if variant == "onnxruntime":
        return DQNController(model, num_threads=1, runtime=variant)
    return DQNController(model, num_threads=1, precision=variant)


class _Shadowed:
    """Plays ``policy`` and times it; on each frame also asks ``other`` (if any) the same."""

    def __init__(
        self, policy: DQNController, other: DQNController | None, keep: list[Any], keep_max: int
    ):
        self.policy, self.other = policy, other
        self.steps = self.agree = 0
        self.keep, self.keep_max = keep, keep_max
        self.times: list[float] = []

    def reset(self, seed: int | None = None) -> None:
        self.policy.reset(seed)

    def act(self, observation: np.ndarray, info: dict[str, Any]) -> int:
        t = time.perf_counter()
        action = self.policy.act(observation, info)
        self.times.append(time.perf_counter() - t)
        d = self.policy.last_decision
        assert d is not None
        self.steps += 1
        if self.other is not None:
            self.agree += int(self.other.decide(observation, d.blocked).action == action)
        if len(self.keep) < self.keep_max:
            self.keep.append((observation.copy(), np.array(info["q"], dtype=float)))
        return action


def run(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default=str(DEFAULT_MODEL_PATH), help="default: the shipped model")
    p.add_argument("--scenarios", default="A,B,C")
    p.add_argument("--episodes", type=int, default=1000, help="recovery episodes per scenario")
    p.add_argument("--seed", type=int, default=12345, help="as lapctl eval's default")
    p.add_argument("--timing-frames", type=int, default=300, help="frames timed per precision")
    p.add_argument("--timing-rounds", type=int, default=3, help="passes over the timed frames")
    p.add_argument(
        "--precisions",
        default="fp32,bf16",
        help="variants, comma-separated: fp32, bf16 (torch) and/or onnxruntime (float32)",
    )
    p.add_argument("--out", default=str(RESULTS / "dqn_runtime" / "dqn_runtime"), help="path stem")
    args = p.parse_args(argv)
    if args.episodes < 1 or args.timing_frames < 1 or args.timing_rounds < 1:
        raise ConfigurationError("--episodes, --timing-frames and --timing-rounds must be >= 1")
    precisions = choices(args.precisions, "--precisions", tuple(VARIANTS))
    torch.set_num_threads(1)
    policies = {prec: _policy(args.model, prec) for prec in precisions}
    loop_times: dict[str, list[float]] = {prec: [] for prec in precisions}
    t_start = time.perf_counter()
    cells: list[dict[str, Any]] = []
    kept: list[Any] = []
    for scen in names(args.scenarios):
        seeds = episode_seeds(args.seed, Cell("dqn", "recover", scen), args.episodes)
        env = make_env("recover", scen, "discrete", policies[precisions[0]].network.image_size)
        try:
            for prec in precisions:
                other = next((policies[x] for x in precisions if x != prec), None)
                shadow = _Shadowed(policies[prec], other, kept, args.timing_frames)
                results = []
                for i, s in enumerate(seeds):
                    results.append(run_episode(env, shadow, s, "recover"))
                    if (i + 1) % 200 == 0:
                        wins = sum(r.success for r in results)
                        print(f"  {scen} {prec}: {i + 1}/{len(seeds)} episodes, {wins} successes")
                loop_times[prec] += shadow.times
                wins = sum(r.success for r in results)
                agreement = None if other is None else shadow.agree / max(shadow.steps, 1)
                cells.append(
                    {
                        "scenario": scen,
                        "precision": prec,
                        "episodes": len(seeds),
                        "successes": wins,
                        "success_rate": wins / len(seeds),
                        "wilson95": list(wilson_interval(wins, len(seeds))),
                        "mean_steps": float(np.mean([r.steps for r in results])),
                        "frames": shadow.steps,
                        "agreement": agreement,
                    }
                )
                print(f"{scen} {prec}: {wins}/{len(seeds)}, agreement {agreement}", flush=True)
        finally:
            env.close()
    timing = time_acts(policies, kept, args.timing_rounds * len(kept))
    for prec, ts in loop_times.items():
        timing[prec]["in_episodes"] = stats_ms(ts)
    extra = {}
    if "onnxruntime" in precisions:
        import onnxruntime

        extra["onnxruntime"] = onnxruntime.__version__
    record = {
        **provenance(
            torch=torch.__version__,
            torch_threads=1,
            cpu_capability=torch.backends.cpu.get_cpu_capability(),
            bf16_native=bf16_is_native("cpu"),
            **extra,
        ),
        "precisions": precisions,
        "model": str(args.model),
        "seed": args.seed,
        "wall_s": time.perf_counter() - t_start,
        "cells": cells,
        "timing": timing,
    }
    m = record["machine"]
    several = len(precisions) > 1
    runtime = f", ONNX Runtime {m['onnxruntime']}" if "onnxruntime" in m else ""
    bf16 = "native" if m["bf16_native"] else "emulated"
    more = f"{m['cpu_capability']}, bfloat16 {bf16}", f"torch {m['torch']}{runtime}, 1 thread"
    more += f"model `{args.model}`", f"wall time {record['wall_s']:.0f} s"
    lines = [
        page_head("DQN policy: " + ", ".join(VARIANTS[x] for x in precisions), record, *more)
        + md_table(
            "scenario | variant | episodes | success | 95 % Wilson CI | mean steps "
            "| same action as the other",
            (
                f"{c['scenario']} | {c['precision']} | {c['episodes']} | "
                f"{100 * c['success_rate']:.2f} % | [{100 * c['wilson95'][0]:.2f}, "
                f"{100 * c['wilson95'][1]:.2f}] | {c['mean_steps']:.1f} | "
                + (
                    "–"
                    if c["agreement"] is None
                    else f"{100 * c['agreement']:.3f} % of {c['frames']}"
                )
                for c in cells
            ),
        ),
        f"Time per frame, `DQNController.act`, one core, median over {len(kept)} frames of these "
        f"episodes x {args.timing_rounds} rounds"
        + (", the variants interleaved" if several else "")
        + "; and in the episodes, between the env's steps (the rules on"
        + (
            "; each frame was also given to the other variant, between two timed calls)"
            if several
            else ")"
        )
        + ":",
        "",
        md_table(
            "variant | act (ms) | p90 (ms) | act with the rules (ms) | p90 (ms) "
            "| in the episodes (ms) | p90 (ms)",
            (
                f"{prec} | {t['plain']['median_ms']:.3f} | {t['plain']['p90_ms']:.3f} | "
                f"{t['with_rules']['median_ms']:.3f} | {t['with_rules']['p90_ms']:.3f} | "
                f"{t['in_episodes']['median_ms']:.3f} | {t['in_episodes']['p90_ms']:.3f}"
                for prec, t in timing.items()
            ),
        ),
    ]
    write_record(args.out, record, "\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main_guard(run, None))
