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

``--snapshot E`` ships ``RUN/snapshots/epE.safetensors`` (a stage kept by
``lapctl train --snapshot-every``) with the card of that stage.

``--add-eval`` adds evaluations to a shipped model's card without touching the
weights: ``ship_model.py --add-eval dqn_recover_C benchmarks/results/suite_scenarios_dqn_5000
--label dqn-fine-tuned --scenarios C`` appends that record's ``dqn-fine-tuned``
cells in C (a suite record holds several controllers; ``--label`` picks one).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from _common import load_record, main_guard, read_json

from lapctl._files import atomic_write_file
from lapctl.errors import ConfigurationError, LapctlError
from lapctl.policies.dqn.config import DQNConfig

MODELS = Path(__file__).resolve().parents[1] / "lapctl" / "assets" / "models"


CELL_KEYS = (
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


def eval_entry(ev: Path, label: str | None = None, scenarios: list[str] | None = None) -> dict:
    """One evaluation record (``lapctl eval`` / ``lapctl bench`` / a suite script) for a card.

    ``label`` keeps the cells of one controller (a suite record holds several);
    ``scenarios`` keeps those scenarios only.
    """
    _, cells, meta = load_record(ev)
    labels = {c.get("controller") for c in cells}
    if label is None and len(labels) > 1:
        raise ConfigurationError(
            f"{ev} holds {', '.join(sorted(map(str, labels)))}: pick one with --label"
        )
    chosen = [
        c
        for c in cells
        if (label is None or c.get("controller") == label)
        and (scenarios is None or c.get("scenario") in scenarios)
    ]
    if not chosen:
        where = ", ".join(scenarios) if scenarios else "any scenario"
        raise ConfigurationError(f"{ev}: no cells of {label or 'the controller'} in {where}")
    try:
        entry = {
            "command": meta["command"],
            "commit": meta.get("commit"),
            "seed": meta["seed"],
            **({"label": label} if label else {}),
            "cells": [{k: c[k] for k in CELL_KEYS} for c in chosen],
        }
    except KeyError as exc:
        raise ConfigurationError(f"{ev}: the record lacks {exc}") from exc
    for c in entry["cells"]:
        ci = c["ci95"]
        if not (isinstance(ci, list) and len(ci) == 2 and all(isinstance(v, float) for v in ci)):
            raise ConfigurationError(f"{ev}: a cell's ci95 is not a pair of numbers: {ci!r}")
    return entry


def _same_eval(a: dict, b: dict) -> bool:
    """The same record and the same cells (an entry without a label is its only controller's)."""

    def key(e: dict) -> tuple:
        cells = frozenset((c["task"], c["scenario"], c["trajectory"]) for c in e["cells"])
        return (e["command"], e.get("commit"), e.get("seed"), cells)

    labels = {a.get("label"), b.get("label")} - {None}
    return key(a) == key(b) and len(labels) <= 1


def card_markdown(name: str, card: dict) -> str:
    """The model card for people."""
    config = card.get("config")
    n_actions = DQNConfig.from_dict(config).n_actions if isinstance(config, dict) else 6
    lines = [
        f"# Model card: lapctl shipped DQN (`{name}.safetensors`)",
        "",
        "The network of Yu et al. (2022), Table 1 (five conv 3x3 + max-pool + ReLU blocks, "
        f"16-16-32-32-64 filters, Q head 1024-256-{n_actions}, move head 1024-128-2), trained by "
        "lapctl's own `lapctl train` command.",
        "",
        "## Training",
        "",
        f"- command: `{card['command']}`",
        *([f"- ({card['command_note']})"] if card.get("command_note") else []),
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
    for ev in card["evaluation"]:
        shown = f" (rows labelled `{ev['label']}`)" if ev.get("label") else ""
        lines += [
            f"Command: `{ev['command']}` (commit `{ev['commit']}`){shown}",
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
    return "\n".join(lines) + "\n"


def _card_md_path(models: Path, name: str) -> Path:
    return models / ("MODEL_CARD.md" if name == "dqn_recover" else f"MODEL_CARD_{name}.md")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path, nargs="?", help="the run folder (not with --add-eval)")
    ap.add_argument("eval", type=Path, nargs="*", help="evaluation records for the card")
    ap.add_argument("--train-command", default=None, help="the exact command that trained the run")
    ap.add_argument("--wall-s", type=float, default=None, help="total training wall time (s)")
    ap.add_argument(
        "--code-commit",
        default=None,
        help="the commit whose training code the run used, when it differs from the one recorded at the end",
    )
    ap.add_argument("--note", default=None, help="a note for the card (how the run was made)")
    ap.add_argument(
        "--command-note", default=None, help="a remark on the training command, shown beside it"
    )
    ap.add_argument(
        "--name",
        default="dqn_recover",
        help="file stem under lapctl/assets/models/ (default dqn_recover, the shipped model; "
        "dqn_recover_C for the model fine-tuned on scenario C)",
    )
    ap.add_argument(
        "--add-eval",
        metavar="NAME",
        default=None,
        help="add the evaluation records to the card of shipped model NAME (weights untouched)",
    )
    ap.add_argument(
        "--snapshot",
        type=int,
        default=None,
        metavar="EPISODE",
        help="ship the run's snapshot RUN/snapshots/ep<EPISODE>.safetensors instead of its "
        "final model; the card's episodes, steps and updates are those of that episode",
    )
    ap.add_argument("--label", default=None, help="the controller label to take from a record")
    ap.add_argument(
        "--scenarios", default=None, help="comma-separated scenarios to take from a record"
    )
    ap.add_argument("--models-dir", type=Path, default=MODELS, help=argparse.SUPPRESS)
    return _run(ap.parse_intermixed_args(argv))


def _run(args: argparse.Namespace) -> int:
    models: Path = args.models_dir
    scenarios = [s for s in args.scenarios.split(",") if s] if args.scenarios else None
    if args.add_eval is not None:
        ship_only = [
            flag
            for flag, value in (
                ("--name", args.name != "dqn_recover"),
                ("--train-command", args.train_command),
                ("--wall-s", args.wall_s is not None),
                ("--code-commit", args.code_commit),
                ("--note", args.note),
                ("--command-note", args.command_note),
            )
            if value
        ]
        if ship_only:
            raise ConfigurationError(
                f"{', '.join(ship_only)}: not with --add-eval (the card keeps its own)"
            )
        name = args.add_eval
        records = [p for p in (args.run, *args.eval) if p is not None]
        if not records:
            raise ConfigurationError("--add-eval needs at least one evaluation record")
        card_path = models / f"{name}.json"
        if not (models / f"{name}.safetensors").is_file() or not card_path.is_file():
            raise ConfigurationError(f"no shipped model {name!r} with a card in {models}")
        card = read_json(card_path)
        if not isinstance(card, dict) or not isinstance(card.get("evaluation"), list):
            raise ConfigurationError(f"{card_path}: not a model card (no evaluation list)")
        for ev in records:
            entry = eval_entry(ev, args.label, scenarios)
            if any(_same_eval(entry, old) for old in card["evaluation"]):
                print(f"ship_model.py: {ev}: already on the card, skipped", file=sys.stderr)
                continue
            card["evaluation"].append(entry)
        _write_card(models, name, card)
        return 0
    if args.run is None or not args.eval:
        raise ConfigurationError("give a run folder and at least one evaluation record")
    name = args.name
    if not name or "/" in name or name.startswith("."):
        raise ConfigurationError(f"--name must be a plain file stem, got {name!r}")
    card = read_json(args.run / "model.json")
    if not isinstance(card, dict):
        raise ConfigurationError(f"{args.run / 'model.json'}: not a model card")
    if args.train_command:
        card["command"] = args.train_command
    if args.wall_s is not None:
        card["wall_s_total"] = args.wall_s
    if args.code_commit:
        card["git_commit_recorded_at_end"] = card.get("git_commit")
        card["git_commit"] = args.code_commit
    if args.note:
        card["note"] = args.note
    if args.command_note:
        card["command_note"] = args.command_note
    card["evaluation"] = [eval_entry(ev, args.label, scenarios) for ev in args.eval]
    weights_path = args.run / "model.safetensors"
    if args.snapshot is not None:
        weights_path = args.run / "snapshots" / f"ep{args.snapshot}.safetensors"
        _snapshot_card(card, args.run, args.snapshot)
    try:
        weights = weights_path.read_bytes()
    except OSError as exc:
        raise ConfigurationError(f"cannot read the run's weights: {exc}") from exc
    models.mkdir(parents=True, exist_ok=True)
    _write_card(models, name, card, weights)
    return 0


def _snapshot_card(card: dict, run: Path, episode: int) -> None:
    """Make the run's final card that of its snapshot at ``episode`` (from ``log.csv``).

    The episodes, env steps and the last-100 statistics are the log's row of
    that episode; the updates follow from the schedule (an update every
    ``train_every`` steps from ``learning_starts`` on, as the trainer does
    once the buffer holds a batch).
    """
    import csv

    try:
        with (run / "log.csv").open(newline="") as fh:
            rows = {int(r["episode"]): r for r in csv.DictReader(fh)}
    except (OSError, KeyError, ValueError) as exc:
        raise ConfigurationError(f"cannot read {run / 'log.csv'}: {exc}") from exc
    if episode not in rows:
        raise ConfigurationError(f"{run / 'log.csv'} has no episode {episode}")
    row, cfg = rows[episode], card.get("config", {})
    try:
        steps = int(row["total_steps"])
        start, every = int(cfg["learning_starts"]), int(cfg["train_every"])
        batch = int(cfg["batch_size"])
        last = (float(row["success_rate_100"]), float(row["mean_return_100"]))
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigurationError(
            f"the run's card or log lacks a field of the schedule: {exc!r}"
        ) from exc
    updates = _snapshot_updates(run / "snapshots" / f"ep{episode}.safetensors")
    if updates is None and (batch > start or not cfg.get("checkpoint_replay", True)):
        raise ConfigurationError("this snapshot does not record its updates, and they follow from the "
                        "schedule only when the batch size is at most learning_starts and the "
                        "replay buffer was checkpointed")  # fmt: skip
    card["final_episodes"] = card["episodes"]
    if "hard_starts" in card:  # counted for the whole run only
        card["hard_starts_final"] = card.pop("hard_starts")
    card["snapshot"] = f"snapshots/ep{episode}.safetensors"
    card["episodes"] = episode
    card["total_steps"] = steps
    if updates is None:
        updates = max(0, steps // every - (start - 1) // every)
    card["updates"] = updates
    card["success_rate_last_100"], card["mean_return_last_100"] = last


def _snapshot_updates(path: Path) -> int | None:
    """The updates a snapshot records in its metadata (snapshots since session 9), or None."""
    from lapctl.policies.dqn.checkpoint import load_model

    try:
        meta = load_model(path).metadata
        return int(meta["updates"]) if "updates" in meta else None
    except (LapctlError, ValueError) as exc:
        raise ConfigurationError(f"cannot read {path}: {exc}") from exc


def _write_card(models: Path, name: str, card: dict, weights: bytes | None = None) -> None:
    """Render first (a card that cannot be rendered writes nothing), then write each file atomically."""
    try:
        md = card_markdown(name, card)
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigurationError(f"the card of {name!r} lacks or mangles a field: {exc!r}") from exc
    if weights is not None:
        atomic_write_file(models / f"{name}.safetensors", lambda fh: fh.write(weights))
    text = json.dumps(card, indent=2, sort_keys=True) + "\n"
    atomic_write_file(models / f"{name}.json", lambda fh: fh.write(text.encode()))
    atomic_write_file(_card_md_path(models, name), lambda fh: fh.write(md.encode()))
    print(md)


if __name__ == "__main__":
    sys.exit(main_guard(main, None))
