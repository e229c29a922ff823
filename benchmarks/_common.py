"""What the benchmark scripts share: where records go, the command that ran, one-line errors,
the record's files, timing statistics and Markdown tables.

The paper's tables are ``lapctl bench --suite scenarios|table2``; the scripts
here measure what the command does not (timings, scaling, training curves,
failure analyses) and record each number with the command behind it.
"""

from __future__ import annotations

import json
import re
import shlex
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from lapctl._files import atomic_write_text
from lapctl._provenance import git_commit, machine_info
from lapctl._signals import run_command
from lapctl.commands._options import names  # "a,b c" -> ["a", "b", "c"]
from lapctl.errors import ConfigurationError
from lapctl.evaluation.report import check_out_dir
from lapctl.evaluation.suite import _machine_text

__all__ = [
    "RESULTS",
    "names",
    "choices",
    "command_line",
    "git_commit",
    "machine",
    "provenance",
    "main_guard",
    "read_json",
    "load_record",
    "write_record",
    "md_table",
    "page_head",
    "stats_ms",
    "median_s",
    "time_acts",
]

#: Where the cited records live.
RESULTS = Path(__file__).resolve().parent / "results"

#: The machine the numbers were measured on (:func:`lapctl._provenance.machine_info`).
machine = machine_info


def command_line() -> str:
    """The command that ran this script, relative to the repository when it can be."""
    script = Path(sys.argv[0]).resolve()
    try:
        shown = str(script.relative_to(Path(__file__).resolve().parent.parent))
    except ValueError:
        shown = str(script)
    return shlex.join([".venv/bin/python", shown, *sys.argv[1:]])


def provenance(**extra: Any) -> dict[str, Any]:
    """A record's head: the command, the commit and the machine (and ``extra`` machine facts)."""
    return {"command": command_line(), "commit": git_commit(), "machine": {**machine(), **extra}}


def choices(text: str, flag: str, allowed: Sequence[str]) -> list[str]:
    """The comma-separated ``text`` of ``flag``, each of ``allowed``, in order, once each."""
    got = list(dict.fromkeys(names(text)))
    if not got or any(x not in allowed for x in got):
        listed = ", ".join(allowed[:-1]) + " and/or " + allowed[-1]
        raise ConfigurationError(f"{flag} must list {listed}, got {text!r}")
    return got


def main_guard(run: Callable[[Sequence[str] | None], Any], argv: Sequence[str] | None) -> int:
    """Run ``run(argv)``; a lapctl error prints one line and exits with status 2.

    SIGINT and SIGTERM stop the run as Ctrl-C does (status 130), even when the
    script was started in the background, where SIGINT comes ignored.
    """
    return run_command(lambda: run(argv), Path(sys.argv[0]).name)


def read_json(path: str | Path) -> Any:
    """The JSON in ``path``; a file that cannot be read or parsed is a ConfigurationError."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigurationError(
            f"cannot read {path}: {getattr(exc, 'strerror', 0) or exc}"
        ) from exc
    except json.JSONDecodeError as exc:
        raise ConfigurationError(f"{path} is not JSON ({exc.msg})") from exc


def load_record(path: str | Path, need_meta: bool = True) -> tuple[Path, list[dict], dict]:
    """A record's ``results.json`` (its path and cells) and ``meta.json`` (``{}`` when it has
    none and ``need_meta`` is false); ``path`` is the record's folder or its ``results.json``."""
    p = Path(path)
    results = p / "results.json" if p.is_dir() else p
    meta_path = results.parent / "meta.json"
    cells = read_json(results)
    meta = read_json(meta_path) if need_meta or meta_path.is_file() else {}
    if not isinstance(cells, list) or not all(isinstance(c, dict) for c in cells):
        raise ConfigurationError(f"{results} is not a results record (a list of cells)")
    if not isinstance(meta, dict):
        raise ConfigurationError(f"{meta_path} is not a results record's meta (an object)")
    return results, cells, meta


def write_record(stem: str | Path, record: Any, page: str, echo: bool = True) -> Path:
    """Write ``stem.json`` (``record``) and ``stem.md`` (``page``), each atomically.

    The folder is made (and checked writable) first; ``echo`` prints the page.
    """
    stem = Path(stem)
    check_out_dir(stem.parent)
    atomic_write_text(stem.with_suffix(".json"), json.dumps(record, indent=1) + "\n")
    atomic_write_text(stem.with_suffix(".md"), page if page.endswith("\n") else page + "\n")
    if echo:
        print(page)
    return stem


def md_table(head: str, rows: Iterable[str]) -> str:
    """A Markdown table of ``"a | b"`` lines; a column whose first cell is a number is
    right-aligned."""
    rows = list(rows)
    number = re.compile(r"^[-+–]?(\d|nan\b)")
    cells = rows[0].split(" | ") if rows else head.split(" | ")
    align = "|".join("---:" if number.match(c) else "---" for c in cells)
    return f"| {head} |\n|{align}|\n" + "".join(f"| {r} |\n" for r in rows)


def page_head(title: str, record: Mapping[str, Any], *more: str) -> str:
    """A page's head: the title, the command, then the commit, the machine and ``more``."""
    facts = [f"Commit: `{record['commit']}`", f"machine: {_machine_text(record['machine'])}"]
    return f"# {title}\n\nCommand: `{record['command']}`\n\n{'; '.join([*facts, *more])}.\n\n"


def stats_ms(seconds: Sequence[float]) -> dict[str, float]:
    """Median, 90th percentile and count of times given in seconds, in milliseconds."""
    ms = np.asarray(seconds, dtype=float) * 1e3
    return {"median_ms": float(np.median(ms)), "p90_ms": float(np.percentile(ms, 90)), "n": ms.size}


def median_s(fn: Callable[[], Any], n: int) -> float:
    """The median wall time of ``n`` calls of ``fn``, in seconds."""
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def time_acts(policies: dict[str, Any], frames: Sequence[tuple[Any, Any]], n: int) -> dict:
    """``DQNController.act`` timed, plain and with ``info["q"]`` (its rules), after a warm pass.

    ``frames`` holds ``(frame, q)`` pairs; ``n`` calls per policy cycle through them, the
    policies interleaved frame by frame so that machine load hits all alike; each call
    starts from a reset. Returns ``{name: {"plain": stats, "with_rules": stats}}``.
    """
    out: dict[str, dict[str, Any]] = {name: {} for name in policies}
    for rules in (False, True):
        times: dict[str, list[float]] = {name: [] for name in policies}
        for i in range(len(frames) + n):
            frame, q = frames[i % len(frames)]
            for name, policy in policies.items():
                policy.reset()
                t = time.perf_counter()
                policy.act(frame, {"q": q} if rules else {})
                if i >= len(frames):  # the first pass warms up
                    times[name].append(time.perf_counter() - t)
        for name, ts in times.items():
            out[name]["with_rules" if rules else "plain"] = stats_ms(ts)
    return out
