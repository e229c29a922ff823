"""Training curves as in the paper's Fig. 8, over at least three seeds per preset.

Reads existing run folders (a folder with ``config.json`` and ``log.csv``, as
``lapctl train`` writes them; ``lapctl train --seeds 1,2,3 --out runs/improved``
makes three), groups them by preset, task, scenario and the rest of the
configuration (a curve never mixes runs of different settings), and for every
group with at least ``--min-seeds`` distinct seeds draws the two panels of
Fig. 8 (success rate and mean return per 100 episodes: mean over the seeds,
± one standard deviation and the min–max range) with
:func:`lapctl.policies.dqn.curves.plot_training_curves`. It records per
group and seed the episodes trained, the final success rate and mean return
per window, and the first episode at which the success rate over the last
``--window`` episodes reached ``--target`` (the issue's target: 99 % within
1000 episodes for the ``improved`` preset in scenario A).

Nothing is trained here. Usage::

    .venv/bin/lapctl train --preset improved --seeds 1,2,3 --episodes 1000 --out runs/improved
    .venv/bin/lapctl train --preset paper --seeds 1,2,3 --out runs/paper
    .venv/bin/python benchmarks/suite_training_curves.py --root runs

Writes ``curves_<group>.png`` (and, with more than one group, ``curves_all.png``
with every group in one figure, one colour each), ``summary.json``, ``summary.csv`` and
``summary.md`` to ``benchmarks/results/suite_training_curves/`` (or ``--out``).
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import io
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from _common import RESULTS, main_guard, md_table, page_head, provenance, write_record

from lapctl.errors import ConfigurationError
from lapctl.evaluation.report import atomic_write_text, check_out_dir
from lapctl.policies.dqn.curves import load_training_log, plot_training_curves

NAME = "suite_training_curves"
#: Config fields that do not change what a run learns (left out of the grouping); the
#: callback settings are no longer config fields but are in older runs' config.json.
_NOT_SETTINGS = {
    "episodes",
    "checkpoint_every",
    "checkpoint_replay",
    "snapshot_every",
    "num_threads",
    "tensorboard",
}


def find_runs(roots: Sequence[Path]) -> list[Path]:
    """Every run folder (``config.json`` beside ``log.csv``) under ``roots``."""
    found: set[Path] = set()
    for root in roots:
        if not root.exists():
            raise ConfigurationError(f"no such folder: {root}")
        candidates = [root] if (root / "config.json").is_file() else []
        candidates += [p.parent for p in root.rglob("config.json")]
        found.update(p.resolve() for p in candidates if (p / "log.csv").is_file())
    return sorted(found)


def group_runs(folders: Sequence[Path]) -> dict[str, list[tuple[int, Path]]]:
    """Runs by setting: ``{label: [(seed, folder), ...]}``, one folder per seed."""
    groups: dict[tuple[str, str, str, str], list[tuple[int, Path]]] = {}
    for folder in folders:
        try:
            data = json.loads((folder / "config.json").read_text())
            config, seed = dict(data["config"]), int(data["seed"])
        except (OSError, KeyError, TypeError, ValueError) as exc:
            raise ConfigurationError(f"{folder}/config.json is not a lapctl run: {exc}") from exc
        settings = {k: v for k, v in sorted(config.items()) if k not in _NOT_SETTINGS}
        digest = hashlib.sha1(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:8]
        key = (str(config["preset"]), str(config["task"]), str(config["scenario"]), digest)
        runs = groups.setdefault(key, [])
        if seed not in {s for s, _ in runs}:  # the same seed twice is the same run
            runs.append((seed, folder))
    variants: dict[tuple[str, str, str], int] = {}
    for key in groups:
        variants[key[:3]] = variants.get(key[:3], 0) + 1
    out = {}
    for key, runs in sorted(groups.items()):
        label = "_".join(key[:3]) + (f"_{key[3]}" if variants[key[:3]] > 1 else "")
        out[label] = sorted(runs)
    return out


def first_reaching(successes: np.ndarray, window: int, target: float) -> int | None:
    """First episode whose last ``window`` episodes reach a success rate of ``target``.

    >>> first_reaching(np.array([0, 1, 1, 1, 1.0]), 2, 1.0)
    3
    """
    if len(successes) < window:
        return None
    rolling = np.convolve(successes, np.ones(window) / window, mode="valid")
    hits = np.flatnonzero(rolling >= target - 1e-12)
    return int(hits[0]) + window if hits.size else None


def seed_row(seed: int, folder: Path, window: int, target: float) -> dict[str, Any]:
    """What one seed's run reached."""
    log = load_training_log(folder)
    n = len(log.episodes)
    last = slice(max(n - window, 0), n)
    return {
        "seed": seed,
        "folder": str(folder),
        "episodes": n,
        "final_success_rate": float(np.mean(log.successes[last])) if n else None,
        "final_mean_return": float(np.mean(log.returns[last])) if n else None,
        "episodes_to_target": first_reaching(log.successes, window, target),
    }


def run(argv: Sequence[str] | None = None) -> int:
    """Parse the arguments, plot every group and write the records."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--root",
        type=Path,
        action="append",
        default=None,
        help="folder searched for run folders (repeatable; default runs)",
    )
    p.add_argument("--min-seeds", type=int, default=3, help="seeds a group needs (default 3)")
    p.add_argument("--window", type=int, default=100, help="episodes per point (default 100)")
    p.add_argument(
        "--target", type=float, default=0.99, help="success rate to reach (default 0.99)"
    )
    p.add_argument("--out", type=Path, default=RESULTS / NAME, help=f"default results/{NAME}")
    args = p.parse_args(argv)
    if args.min_seeds < 1 or args.window < 1 or not 0.0 < args.target <= 1.0:
        raise ConfigurationError("--min-seeds and --window must be >= 1, --target in (0, 1]")
    groups = group_runs(find_runs(args.root or [Path("runs")]))
    kept = {k: v for k, v in groups.items() if len(v) >= args.min_seeds}
    for label, runs in groups.items():
        if label not in kept:
            print(
                f"note: {label} has {len(runs)} seed(s), fewer than --min-seeds "
                f"{args.min_seeds}: skipped",
                file=sys.stderr,
            )
    if not kept:
        raise ConfigurationError(
            f"no group of run folders has {args.min_seeds} seeds; train them with "
            "`lapctl train --seeds 1,2,3 --out runs/<preset>`"
        )
    out = check_out_dir(args.out)
    records = []
    for label, runs in kept.items():
        rows = [seed_row(s, f, args.window, args.target) for s, f in runs]
        reached = [r["episodes_to_target"] for r in rows]
        shortest = min(r["episodes"] for r in rows)
        curve = None
        if shortest >= args.window:
            curve = plot_training_curves(
                [f for _, f in runs],
                out / f"curves_{label}.png",
                args.window,
                f"{label}: {len(runs)} seeds, {args.window} episodes per point",
            ).name
        finals = [r["final_success_rate"] for r in rows if r["final_success_rate"] is not None]
        records.append(
            {
                "group": label,
                "config": json.loads((runs[0][1] / "config.json").read_text())["config"],
                "seeds": [s for s, _ in runs],
                "curves": curve,
                "shortest_run_episodes": shortest,
                "final_success_rate_mean": float(np.mean(finals)) if finals else None,
                "final_success_rate_std": float(np.std(finals)) if finals else None,
                "episodes_to_target_mean": (
                    float(np.mean(reached)) if all(v is not None for v in reached) else None
                ),
                "seeds_reaching_target": sum(v is not None for v in reached),
                "runs": rows,
            }
        )
    # every group in one figure (the presets side by side, as Fig. 8 would compare them)
    plotted = {r["group"]: [f for _, f in kept[r["group"]]] for r in records if r["curves"]}
    together = None
    if len(plotted) > 1:
        together = plot_training_curves(
            plotted,
            out / "curves_all.png",
            args.window,
            f"{len(plotted)} groups, {args.window} episodes per point",
        ).name
    meta = {
        "suite": NAME,
        "curves_all": together,
        **provenance(),
        "window": args.window,
        "target": args.target,
        "min_seeds": args.min_seeds,
    }
    atomic_write_text(out / "summary.csv", _csv(records))
    table = _table(records, args.window, args.target)
    if together:
        table += f"\nAll groups in one figure: {together}\n"
    page = page_head(NAME, meta) + table
    write_record(out / "summary", {"meta": meta, "groups": records}, page, echo=False)
    print(table)
    print(f"{len(records)} group(s); results in {out}/")
    return 0


def _csv(records: Sequence[dict[str, Any]]) -> str:
    buf = io.StringIO()
    fields = ["group", "seed", "episodes", "final_success_rate", "final_mean_return"]
    fields += ["episodes_to_target", "folder"]
    w = csv.DictWriter(buf, fieldnames=fields)
    w.writeheader()
    for rec in records:
        for r in rec["runs"]:
            w.writerow({"group": rec["group"], **{k: r[k] for k in fields[1:]}})
    return buf.getvalue()


def _table(records: Sequence[dict[str, Any]], window: int, target: float) -> str:
    def row(r: dict[str, Any]) -> str:
        mean, std = r["final_success_rate_mean"], r["final_success_rate_std"]
        per_seed = ", ".join(
            "–" if x["episodes_to_target"] is None else str(x["episodes_to_target"])
            for x in r["runs"]
        )
        return (
            f"{r['group']} | {','.join(map(str, r['seeds']))} | {r['shortest_run_episodes']} "
            f"| {'–' if mean is None else f'{100 * mean:.1f} ± {100 * std:.1f} %'} "
            f"| {per_seed} | {r['curves'] or '–'}"
        )

    return md_table(
        f"group | seeds | episodes (shortest) | final success per {window} (mean ± s.d.) "
        f"| episodes to {100 * target:g} % (per seed) | curves",
        map(row, records),
    )


if __name__ == "__main__":
    sys.exit(main_guard(run, None))
