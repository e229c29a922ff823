"""Summarise DQN training runs side by side: what each changed and how it learned.

For every run folder given (each written by ``lapctl train`` or
:class:`~lapctl.policies.dqn.Trainer`), the table lists the configuration
fields that differ from the run's preset, the success rate per 100 episodes
at chosen episodes, the episodes until it first reached 99 %, and how the
failures of the last 200 episodes ended: out of the failure box on the first
step, out of it later, or timed out. Runs stopped early show the episodes
they reached.

Usage::

    .venv/bin/python benchmarks/dqn_experiments.py runs/exp/base_s1 runs/exp/bf_e0_s1 \\
        --out benchmarks/results/dqn_experiments

Writes ``<out>/summary.md`` and ``<out>/summary.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from _common import main_guard, md_table, page_head, provenance, write_record

from lapctl.errors import ConfigurationError
from lapctl.policies.dqn.config import PRESETS, DQNConfig
from lapctl.policies.dqn.trainer import read_log

CHECKPOINTS = (250, 500, 750, 1000)


def summarise(run: Path) -> dict:
    """The row of one run folder."""
    cfg_data = json.loads((run / "config.json").read_text())
    cfg = DQNConfig.from_dict(cfg_data["config"])
    base = PRESETS.get(cfg.preset, DQNConfig())
    skip = {
        "episodes",
        "num_threads",
        "scenario",
        "task",
    }
    changed = {k: v for k, v in cfg.to_dict().items() if k not in skip and v != getattr(base, k)}
    rows = read_log(run / "log.csv")
    rate = {int(r["episode"]): float(r["success_rate_100"]) for r in rows}
    at = {str(e): rate.get(e) for e in CHECKPOINTS}
    first99 = next(
        (
            int(r["episode"])
            for r in rows
            if int(r["episode"]) >= 100 and float(r["success_rate_100"]) >= 0.99
        ),
        None,
    )
    max_steps = max(int(r["steps"]) for r in rows) if rows else 0
    tail = rows[-200:]
    ends = {"first_step": 0, "later": 0, "timeout": 0}
    for r in tail:
        if r["success"] == "1":
            continue
        steps = int(r["steps"])
        if steps >= max_steps:  # the step limit (no episode runs longer)
            ends["timeout"] += 1
        elif steps == 1:
            ends["first_step"] += 1
        else:
            ends["later"] += 1
    return {
        "run": str(run),
        "preset": cfg.preset,
        "seed": cfg_data.get("seed"),
        "scenario": cfg.scenario,
        "changed": changed,
        "episodes": len(rows),
        "success_at": at,
        "first_99": first99,
        "last_200_failures": ends,
        "wall_s": float(rows[-1]["wall_s"]) if rows else None,
    }


def run(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="run folders")
    parser.add_argument("--out", default="benchmarks/results/dqn_experiments")
    parser.add_argument("--note", default="", help="a paragraph printed above the table")
    args = parser.parse_args(argv)
    for run in map(Path, args.runs):
        if not (run / "config.json").exists() or not (run / "log.csv").exists():
            raise ConfigurationError(
                f"{run} is not a training run folder (config.json and log.csv)"
            )
    record = {**provenance(), "runs": [summarise(Path(run)) for run in args.runs]}

    def row(s: dict) -> str:
        changed = ", ".join(f"{k}={v}" for k, v in s["changed"].items()) or "–"
        at = (s["success_at"][str(e)] for e in CHECKPOINTS)
        cells = " | ".join("–" if v is None else f"{100 * v:.0f} %" for v in at)
        f = s["last_200_failures"]
        return (
            f"`{s['run']}` | {s['seed']} | {changed} | {s['episodes']} | {cells} | "
            f"{s['first_99'] or '–'} | {f['first_step']} / {f['later']} / {f['timeout']} | "
            f"{s['wall_s']:.0f}"
        )

    head = " | ".join(f"ep {e}" for e in CHECKPOINTS)
    table = md_table(
        f"run | seed | changed from the preset | episodes | {head} | first ≥ 99 % "
        "| last 200: first-step / later / timeout failures | wall (s)",
        map(row, record["runs"]),
    )
    note = f"{args.note}\n\n" if args.note else ""
    page = page_head("DQN training runs compared", record) + note + table
    write_record(Path(args.out) / "summary", record, page)
    return 0


if __name__ == "__main__":
    sys.exit(main_guard(run, None))
