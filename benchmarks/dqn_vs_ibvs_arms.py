"""A DQN trained on another arm, scope or roll against IBVS on the same seeded recovery episodes.

Issue 24's DQN item: a DQN trained for a 30° scope with roll on the LBR iiwa,
against IBVS on the same episodes. ``lapctl bench`` plays the default arm; this
script plays ``lapctl/LapRecover-v0`` with the model's own ``arm``,
``scope_angle_deg`` and ``roll`` (from its stored config; flags override them),
every controller on the episode seeds of ``lapctl bench``
(:func:`lapctl.evaluation.cells.episode_seeds`: the same start states for
every controller), and reports each one's success with its 95 % Wilson
interval, mean steps, the largest RCM error and the largest horizon error, and
the paired outcome of the DQN and each IBVS on the same episodes.

Controllers (``--controllers``):

* ``dqn``: the model (greedy, :class:`~lapctl.policies.dqn.policy.DQNController`)
  in the discrete env with the model's actions (roll+ and roll- with roll);
* ``ibvs-discrete``: the IBVS-QP step quantised to the paper's six actions
  (``make_policy("ibvs-discrete", arm=env.arm)``, the oblique scope's Jacobian)
  in the same discrete env: it never rolls;
* ``ibvs``: the continuous IBVS-QP (``make_policy("ibvs", arm=env.arm)``, with
  ``step_limits=STEP_LIMITS_ROLL`` where the model rolls: its fourth component,
  the horizon bounded), in the continuous env with the model's roll (the same
  start states: a reset does not depend on the action space).

Usage::

    .venv/bin/python benchmarks/dqn_vs_ibvs_arms.py --model runs/dqn_iiwa30/model.safetensors \\
        --episodes 50 --out benchmarks/results/dqn_vs_ibvs_arms

writes ``dqn_vs_ibvs_arms.json`` and ``.md`` under ``--out`` and prints the page.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from _common import RESULTS, choices, main_guard, md_table, page_head, provenance, write_record

from lapctl.errors import ConfigurationError
from lapctl.evaluation.cells import Cell, episode_seeds
from lapctl.evaluation.episode import EpisodeResult, run_episode
from lapctl.evaluation.summary import summarise
from lapctl.kinematics import STEP_LIMITS_ROLL
from lapctl.policies.base import make_policy
from lapctl.policies.dqn.checkpoint import TRAINING_FORMAT, load_training_state
from lapctl.policies.dqn.policy import DQNController
from lapctl.task import make_env

CONTROLLERS = ("dqn", "ibvs-discrete", "ibvs")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--model", required=True, help="a DQN model or training checkpoint.pt")
    p.add_argument("--episodes", type=int, default=50, help="episodes per controller (50)")
    p.add_argument("--seed", type=int, default=0, help="the episode seeds' root (0)")
    p.add_argument("--scenario", help="A, B or C (default: the model's; mixed: A)")
    p.add_argument("--arm", help="the arm (default: the model's)")
    p.add_argument("--scope-angle", type=int, help="the scope angle (default: the model's)")
    p.add_argument("--controllers", default=",".join(CONTROLLERS), help="dqn,ibvs-discrete,ibvs")
    p.add_argument(
        "--label", default="", help="a note for the page (e.g. the checkpoint's episode)"
    )
    p.add_argument("--out", type=Path, default=RESULTS / "dqn_vs_ibvs_arms", help="record folder")
    return p


def _play(name: str, env: Any, policy: Any, seeds: list[int]) -> list[EpisodeResult]:
    t0 = time.perf_counter()
    results = [run_episode(env, policy, seed=s, task="recover") for s in seeds]
    print(f"{name}: {len(seeds)} episodes in {time.perf_counter() - t0:.1f} s", flush=True)
    return results


def _trained_episodes(path: str, dqn: DQNController) -> int | None:
    """The training episodes behind the weights (a model's metadata, a checkpoint's counters)."""
    if "episodes" in dqn.metadata:
        return int(dqn.metadata["episodes"])
    if dqn.metadata.get("format") == TRAINING_FORMAT:
        return int(load_training_state(path)["counters"]["episode"])
    return None


def _paired(a: list[EpisodeResult], b: list[EpisodeResult]) -> dict[str, int]:
    pairs = [(x.success, y.success) for x, y in zip(a, b, strict=True)]
    return {
        "both": sum(x and y for x, y in pairs),
        "dqn_only": sum(x and not y for x, y in pairs),
        "ibvs_only": sum(y and not x for x, y in pairs),
        "neither": sum(not x and not y for x, y in pairs),
    }


def _or_unknown(v: Any) -> str:
    return "?" if v is None else str(v)


def _mm(v: Any) -> str:
    return "–" if v is None else f"{1e3 * v:.4f}"


def _deg(v: Any) -> str:
    return "–" if v is None else f"{v:.2f}"


def _markdown(rec: dict[str, Any]) -> str:
    env = rec["env"]
    more = [
        f"model `{rec['model']}` ({_or_unknown(rec['model_episodes'])} training episodes)",
        f"{env['arm']}, {env['scope_angle_deg']}° scope, scenario {env['scenario']}, "
        f"{env['image_size']} px, {rec['episodes']} episodes (seed root {rec['seed']})",
    ]
    if rec["label"]:
        more.append(rec["label"])
    head = page_head("DQN against IBVS on another arm and scope", rec, *more)
    rows = [
        f"{c['controller']} | {c['env_roll']} | {c['successes']}/{c['episodes']} | "
        f"{c['ci95'][0]:.3f}–{c['ci95'][1]:.3f} | {c['mean_steps']:.1f} | "
        f"{_mm(c['max_rcm_error_m'])} | {_deg(c['max_horizon_error_deg'])} | "
        f"{c['limit_violations']}"
        for c in rec["cells"]
    ]
    table = md_table(
        "controller | env roll | success | 95 % Wilson | mean steps | RCM max mm | "
        "horizon max ° | limit violations",
        rows,
    )
    paired = ""
    if rec["paired"]:
        prow = [
            f"{k} | {v['both']} | {v['dqn_only']} | {v['ibvs_only']} | {v['neither']}"
            for k, v in rec["paired"].items()
        ]
        paired = "\nThe same episodes, paired:\n\n" + md_table(
            "dqn against | both succeed | dqn only | the other only | neither", prow
        )
    return head + table + paired


def run(argv: Sequence[str] | None) -> int:
    """Play the controllers and write the record; returns the exit status."""
    args = _parser().parse_args(argv)
    controllers = choices(args.controllers, "--controllers", CONTROLLERS)
    if args.episodes < 1:
        raise ConfigurationError(f"--episodes must be >= 1, got {args.episodes}")
    dqn = DQNController(args.model, num_threads=1)
    cfg = dqn.config
    if cfg is None:
        raise ConfigurationError(f"{args.model} stores no config: its arm and scope are unknown")
    if cfg.task != "recover":
        raise ConfigurationError(f"{args.model} was trained for {cfg.task!r}, not 'recover'")
    scenario = args.scenario or ("A" if cfg.scenario == "mixed" else cfg.scenario)
    arm = args.arm or cfg.arm
    angle = cfg.scope_angle_deg if args.scope_angle is None else args.scope_angle
    size = dqn.network.image_size
    common = dict(image_size=size, arm=arm, scope_angle_deg=angle)
    seeds = episode_seeds(args.seed, Cell("dqn", "recover", scenario), args.episodes)
    results: dict[str, list[EpisodeResult]] = {}
    rolls: dict[str, bool] = {}
    discrete = make_env("recover", scenario, "discrete", roll=cfg.roll, **common)
    try:
        dqn.check_env(discrete)  # a model trained without roll in a roll env: refused here
        for name in controllers:
            if name == "dqn":
                results[name] = _play(name, discrete, dqn, seeds)
            elif name == "ibvs-discrete":
                policy = make_policy("ibvs-discrete", arm=discrete.unwrapped.arm)
                results[name] = _play(name, discrete, policy, seeds)
            else:
                continue
            rolls[name] = cfg.roll
    finally:
        discrete.close()
    if "ibvs" in controllers:  # the continuous IBVS-QP rolls where the model's env does
        continuous = make_env("recover", scenario, "continuous", roll=cfg.roll, **common)
        try:
            limits = {"step_limits": STEP_LIMITS_ROLL} if cfg.roll else {}
            policy = make_policy("ibvs", arm=continuous.unwrapped.arm, **limits)
            results["ibvs"] = _play("ibvs", continuous, policy, seeds)
            rolls["ibvs"] = cfg.roll
        finally:
            continuous.close()
    cells = []
    for name in controllers:
        cell = summarise(Cell(name, "recover", scenario, "-"), results[name], size).to_dict()
        cells.append({**cell, "env_roll": rolls[name]})
    paired = {}
    if "dqn" in results:
        paired = {k: _paired(results["dqn"], v) for k, v in results.items() if k != "dqn"}
    record = {
        **provenance(),
        "model": str(args.model),
        "model_episodes": _trained_episodes(args.model, dqn),
        "model_config": cfg.to_dict(),
        "label": args.label,
        "seed": args.seed,
        "episodes": args.episodes,
        "episode_seeds": seeds,
        "env": {"arm": arm, "scope_angle_deg": angle, "scenario": scenario, "image_size": size},
        "cells": cells,
        "paired": paired,
    }
    write_record(args.out / "dqn_vs_ibvs_arms", record, _markdown(record))
    return 0


if __name__ == "__main__":
    sys.exit(main_guard(run, None))
