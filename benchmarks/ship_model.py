"""Ship a trained DQN: copy a run's model into the package with its model card.

Reads ``RUN/model.safetensors`` and ``RUN/model.json`` (written by
``lapctl train``), the evaluation results ``EVAL/results.json`` and
``EVAL/meta.json`` (written by ``lapctl eval`` / ``lapctl bench``), and writes

* ``lapctl/assets/models/dqn_recover.safetensors`` (the weights, unchanged),
* ``lapctl/assets/models/dqn_recover.json`` (the card: training facts, the
  evaluation per cell, the commands that reproduce both),
* ``lapctl/assets/models/MODEL_CARD.md`` (the same, for people).

``--name dqn_recover_C`` writes ``dqn_recover_C.safetensors``, ``.json`` and
``MODEL_CARD_dqn_recover_C.md`` instead (a model fine-tuned for one scenario).

Usage::

    .venv/bin/python benchmarks/ship_model.py runs/dqn_ship eval-out [--train-command "..."]
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

MODELS = Path(__file__).resolve().parents[1] / "lapctl" / "assets" / "models"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("eval", type=Path, nargs="+")
    ap.add_argument("--train-command", default=None, help="the exact command that trained the run")
    ap.add_argument("--wall-s", type=float, default=None, help="total training wall time (s)")
    ap.add_argument(
        "--code-commit",
        default=None,
        help="the commit whose training code the run used, when it differs from the one recorded at the end",
    )
    ap.add_argument("--note", default=None, help="a note for the card (how the run was made)")
    ap.add_argument(
        "--name",
        default="dqn_recover",
        help="file stem under lapctl/assets/models/ (default dqn_recover, the shipped model; "
        "dqn_recover_C for the model fine-tuned on scenario C)",
    )
    args = ap.parse_args()
    card = json.loads((args.run / "model.json").read_text())
    if args.train_command:
        card["command"] = args.train_command
    if args.wall_s is not None:
        card["wall_s_total"] = args.wall_s
    if args.code_commit:
        card["git_commit_recorded_at_end"] = card["git_commit"]
        card["git_commit"] = args.code_commit
    if args.note:
        card["note"] = args.note
    evals = []
    for ev in args.eval:
        meta = json.loads((ev / "meta.json").read_text())
        cells = json.loads((ev / "results.json").read_text())
        evals.append(
            {
                "command": meta["command"],
                "commit": meta.get("commit"),
                "seed": meta["seed"],
                "cells": [
                    {
                        k: c[k]
                        for k in (
                            "task",
                            "scenario",
                            "trajectory",
                            "episodes",
                            "successes",
                            "success_rate",
                            "ci95",
                            "mean_steps",
                            "center_error_px",
                        )
                    }
                    for c in cells
                ],
            }
        )
    card["evaluation"] = evals
    MODELS.mkdir(parents=True, exist_ok=True)
    name = args.name
    if not name or "/" in name or name.startswith("."):
        ap.error(f"--name must be a plain file stem, got {name!r}")
    shutil.copyfile(args.run / "model.safetensors", MODELS / f"{name}.safetensors")
    (MODELS / f"{name}.json").write_text(json.dumps(card, indent=2, sort_keys=True) + "\n")
    card_md = "MODEL_CARD.md" if name == "dqn_recover" else f"MODEL_CARD_{name}.md"
    lines = [
        f"# Model card: lapctl shipped DQN (`{name}.safetensors`)",
        "",
        "The network of Yu et al. (2022), Table 1 (five conv 3x3 + max-pool + ReLU blocks, "
        "16-16-32-32-64 filters, Q head 1024-256-6, move head 1024-128-2), trained by lapctl's own "
        "`lapctl train` command.",
        "",
        "## Training",
        "",
        f"- command: `{card['command']}`",
        f"- preset: `{card['preset']}`, task `{card['task']}`, scenario `{card['scenario']}`, seed {card['seed']}",
        f"- episodes: {card['episodes']}, env steps: {card['total_steps']}, updates: {card['updates']}",
        f"- success in the last 100 training episodes: {100 * card['success_rate_last_100']:.0f} %",
        f"- wall time: {card.get('wall_s_total', card['wall_s_last_call']):.0f} s on "
        f"{card['machine']['platform']} ({card['machine']['cpu_count']} CPUs, torch threads "
        f"{card['machine']['torch_threads']}, device {card['machine']['device']}, torch {card['machine']['torch']})",
        f"- git commit of the training code: `{card['git_commit']}`",
        f"- parameters: {card['parameters']}",
        *([f"- note: {card['note']}"] if card.get("note") else []),
        "",
        "## Evaluation (fresh seeds, never seen in training)",
        "",
    ]
    for ev in evals:
        lines += [
            f"Command: `{ev['command']}` (commit `{ev['commit']}`)",
            "",
            "| task | scenario | trajectory | episodes | success | 95 % Wilson CI | mean steps |",
            "|---|---|---|---:|---:|---|---:|",
        ]
        for c in ev["cells"]:
            lo, hi = c["ci95"]
            lines.append(
                f"| {c['task']} | {c['scenario']} | {c['trajectory']} | {c['episodes']} | "
                f"{100 * c['success_rate']:.2f} % | [{100 * lo:.2f}, {100 * hi:.2f}] | {c['mean_steps']:.1f} |"
            )
        lines.append("")
    (MODELS / card_md).write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
