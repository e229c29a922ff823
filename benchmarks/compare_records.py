"""Compare two benchmark records episode by episode: are they the same run?

Two records of the same cells and seeds (``lapctl bench``, ``lapctl eval`` or
a suite script's ``results.json``) made at two commits, on two back-ends or
before and after a change that should not change behaviour: for every cell
in both, how many episodes end the same (success and final centring error),
and the ratio of the env's and the controller's time per step.

Usage::

    .venv/bin/python benchmarks/compare_records.py OLD NEW [--tolerance-px 1e-9] [--out DIR]

``OLD`` and ``NEW`` are record folders (or their ``results.json``). Prints a
table; with ``--out`` also writes ``compare.json`` and ``compare.md`` there.
Exits with status 1 when an episode differs (``--allow-differences`` turns
that off), 2 on bad input.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from _common import load_record, main_guard, md_table, provenance, write_record

from lapctl.errors import ConfigurationError


def _record(path: str | Path) -> tuple[Path, list[dict[str, Any]], dict[str, Any]]:
    """The record's ``results.json`` cells and its ``meta.json`` (``{}`` if none)."""
    results, cells, meta = load_record(path, need_meta=False)
    for c in cells:
        missing = {"controller", "task", "scenario", "episode_success"} - set(c)
        if missing:
            raise ConfigurationError(f"{results}: a cell lacks {', '.join(sorted(missing))}")
    return results, cells, meta


def _key(c: dict[str, Any]) -> tuple[str, str, str, str]:
    return (c["controller"], c["task"], c["scenario"], c.get("trajectory", "-"))


def _same_error(a: float | None, b: float | None, tol: float) -> bool:
    if a is None or b is None:  # non-finite errors are written as null
        return a is None and b is None
    return math.isclose(a, b, rel_tol=0.0, abs_tol=tol)


def compare(
    old: Sequence[dict[str, Any]], new: Sequence[dict[str, Any]], tol_px: float
) -> list[dict[str, Any]]:
    """One row per cell found in both records."""
    by_key = {_key(c): c for c in old}
    rows = []
    for c in new:
        o = by_key.get(_key(c))
        if o is None:
            continue
        n = min(len(o["episode_success"]), len(c["episode_success"]))
        same_success = sum(
            a == b for a, b in zip(o["episode_success"][:n], c["episode_success"][:n], strict=True)
        )
        errors_o = o.get("episode_center_error_px") or [None] * n
        errors_n = c.get("episode_center_error_px") or [None] * n
        same_error = sum(
            _same_error(a, b, tol_px) for a, b in zip(errors_o[:n], errors_n[:n], strict=True)
        )
        rows.append(
            {
                "controller": c["controller"],
                "task": c["task"],
                "scenario": c["scenario"],
                "trajectory": c.get("trajectory", "-"),
                "episodes": n,
                "same_success": same_success,
                "same_final_error": same_error,
                "successes_old": sum(o["episode_success"][:n]),
                "successes_new": sum(c["episode_success"][:n]),
                "env_step_ms_old": o.get("env_step_ms"),
                "env_step_ms_new": c.get("env_step_ms"),
                "step_ms_old": o.get("step_ms"),
                "step_ms_new": c.get("step_ms"),
            }
        )
    return rows


def _pair(a: float | None, b: float | None, spec: str) -> str:
    return "–" if a is None or b is None else f"{a:{spec}} / {b:{spec}}"


def markdown(rows: Sequence[dict[str, Any]], old: Path, new: Path, meta: dict[str, Any]) -> str:
    """The comparison as a Markdown page."""

    def row(r: dict[str, Any]) -> str:
        env_o, env_n = r["env_step_ms_old"], r["env_step_ms_new"]
        env = _pair(env_o, env_n, ".2f")
        if env != "–":
            env += f" ({env_o / env_n:.2f}x)" if env_o and env_n else " (–x)"
        return (
            f"{r['controller']} | {r['task']} | {r['scenario']} | {r['trajectory']} "
            f"| {r['episodes']} | {r['same_success']} | {r['same_final_error']} "
            f"| {r['successes_old']} / {r['successes_new']} | {env} "
            f"| {_pair(r['step_ms_old'], r['step_ms_new'], '.3f')}"
        )

    table = md_table(
        "controller | task | scen. | traj. | episodes | same success | same final error "
        "| successes old / new | env ms/step old / new (ratio) | ctrl ms/step old / new",
        map(row, rows),
    )
    return (
        f"# compare_records\n\nCommand: `{meta['command']}`\n\n"
        f"Old: `{old}` (commit `{meta['old_commit']}`); new: `{new}` (commit "
        f"`{meta['new_commit']}`). Timings come from two runs: compare them only when the "
        f"machine was equally loaded.\n\n{table}"
    )


def run(argv: Sequence[str] | None = None) -> int:
    """Parse the arguments, compare, print and (``--out``) write."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("old", help="a record folder or its results.json")
    p.add_argument("new", help="a record folder or its results.json")
    p.add_argument(
        "--tolerance-px",
        type=float,
        default=1e-9,
        help="final centring errors this close count as the same (default 1e-9 px)",
    )
    p.add_argument("--out", default=None, help="write compare.json and compare.md here")
    p.add_argument(
        "--allow-differences", action="store_true", help="exit 0 even when episodes differ"
    )
    args = p.parse_args(argv)
    if not (args.tolerance_px >= 0 and math.isfinite(args.tolerance_px)):
        raise ConfigurationError(f"--tolerance-px must be >= 0, got {args.tolerance_px}")
    old_path, old, old_meta = _record(args.old)
    new_path, new, new_meta = _record(args.new)
    rows = compare(old, new, args.tolerance_px)
    if not rows:
        raise ConfigurationError("the two records have no cell in common")
    meta = {
        **provenance(),
        "old": str(old_path),
        "new": str(new_path),
        "old_commit": old_meta.get("commit"),
        "new_commit": new_meta.get("commit"),
        "tolerance_px": args.tolerance_px,
    }
    page = markdown(rows, old_path, new_path, meta)
    print(page, end="")
    if args.out is not None:
        write_record(Path(args.out) / "compare", {"meta": meta, "rows": rows}, page, echo=False)
    differ = sum(r["episodes"] - min(r["same_success"], r["same_final_error"]) for r in rows)
    if differ:
        print(f"{differ} episodes end differently", file=sys.stderr)
        return 0 if args.allow_differences else 1
    print(f"every one of {sum(r['episodes'] for r in rows)} episodes ends the same")
    return 0


if __name__ == "__main__":
    sys.exit(main_guard(run, None))
