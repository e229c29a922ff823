"""The DQN's demonstrator with and without its safety margin: recovery on the same episodes.

The demonstrator of learning from demonstrations
(:func:`lapctl.policies.dqn.demos.make_demonstrator`) is the discrete IBVS on
ground truth. With ``safety_margin=DEMO_SAFETY_MARGIN`` it passes over a move
whose linearised prediction leaves the failure box less the margin; without one it
is ``lapctl bench``'s nearest rule (on ground truth: not a bench cell). Both play
the same recovery episodes (``lapctl bench``'s seeds of each scenario's cell),
and the record gives each one's successes with Wilson intervals, mean steps and the
episodes that only one of them loses. ``--source tracker`` plays the vision
tracker's ``ibvs-discrete`` (bench's) instead of ground truth.

Usage::

    .venv/bin/python benchmarks/demonstrator_margin.py [--scenarios A,B,C,D] [--episodes 500] \
        [--seed 4242] [--source oracle|tracker] [--out benchmarks/results/demonstrator_margin]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from _common import choices, md_table, page_head, provenance, write_record
from tqdm import tqdm

import lapctl  # noqa: F401
from lapctl.evaluation.cells import Cell, episode_seeds
from lapctl.evaluation.controllers import scope_model
from lapctl.evaluation.episode import run_episode
from lapctl.evaluation.statistics import wilson_interval
from lapctl.policies import make_policy
from lapctl.policies.dqn.demos import DEMO_SAFETY_MARGIN
from lapctl.policies.ibvs.feature_source import OracleFeatureSource
from lapctl.task import SCENARIOS, make_env

RULES = {"nearest": None, "margin": DEMO_SAFETY_MARGIN}


def play(scenario: str, rule: str, source: str, seeds: list[int]) -> tuple[list[bool], float]:
    """Each episode's success, and the mean steps, of ``rule`` in ``scenario``."""
    options = {"feature_source": OracleFeatureSource()} if source == "oracle" else {}
    policy = make_policy("ibvs-discrete", safety_margin=RULES[rule], **options, **scope_model(0.0))
    env = make_env("recover", scenario, "discrete", 128, "-")  # as lapctl bench makes it
    bar = tqdm(seeds, desc=f"{scenario} {rule}", unit="ep", leave=False)
    out = [run_episode(env, policy, s, "recover") for s in bar]
    env.close()
    return [r.success for r in out], sum(r.steps for r in out) / len(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", default="A,B,C,D")
    ap.add_argument("--episodes", type=int, default=500)
    ap.add_argument("--seed", type=int, default=4242)
    ap.add_argument("--source", choices=("oracle", "tracker"), default="oracle")
    ap.add_argument("--out", default="benchmarks/results/demonstrator_margin")
    args = ap.parse_args()
    scenarios = choices(args.scenarios, "--scenarios", SCENARIOS)
    rows = []
    t0 = time.perf_counter()
    for scenario in scenarios:
        seeds = episode_seeds(args.seed, Cell("ibvs-discrete", "recover", scenario), args.episodes)
        played = {rule: play(scenario, rule, args.source, seeds) for rule in RULES}
        for rule, (success, mean_steps) in played.items():
            other = played["margin" if rule == "nearest" else "nearest"][0]
            k = sum(success)
            rows.append(
                {
                    "scenario": scenario,
                    "rule": rule,
                    "safety_margin": RULES[rule],
                    "episodes": len(seeds),
                    "successes": k,
                    "ci95": wilson_interval(k, len(seeds)),
                    "mean_steps": mean_steps,
                    "lost_only_here": [
                        s for s, a, b in zip(seeds, success, other, strict=True) if b and not a
                    ],
                }
            )
            print({key: v for key, v in rows[-1].items() if key != "lost_only_here"}, flush=True)
    meta = {
        **provenance(),
        "date": time.strftime("%Y-%m-%d"),
        "source": args.source,
        "seed": args.seed,
        "wall_s": round(time.perf_counter() - t0, 1),
    }
    table = md_table(
        "scenario | rule | successes | 95 % Wilson | mean steps | lost by this rule only",
        (
            f"{r['scenario']} | {r['rule']} | {r['successes']} / {r['episodes']} | "
            f"[{100 * r['ci95'][0]:.2f}, {100 * r['ci95'][1]:.2f}] % | {r['mean_steps']:.2f} | "
            f"{len(r['lost_only_here'])}"
            for r in rows
        ),
    )
    page = page_head(
        f"The demonstrator's safety margin ({args.source} features)", meta, meta["date"]
    )
    write_record(Path(args.out) / "demonstrator_margin", {"meta": meta, "rows": rows}, page + table)


if __name__ == "__main__":
    main()
