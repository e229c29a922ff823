"""What the benchmark scripts share: where records go, the command that ran, one-line errors.

The paper's tables are ``lapctl bench --suite scenarios|table2``; the scripts
here measure what the command does not (timings, scaling, training curves,
failure analyses) and record each number with the command behind it.
"""

from __future__ import annotations

import shlex
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from lapctl._provenance import git_commit, machine_info
from lapctl._signals import run_command
from lapctl.commands.bench import _names as names  # "a,b c" -> ["a", "b", "c"]

__all__ = ["RESULTS", "names", "command_line", "git_commit", "machine", "main_guard"]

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


def main_guard(run: Callable[[Sequence[str] | None], Any], argv: Sequence[str] | None) -> int:
    """Run ``run(argv)``; a lapctl error prints one line and exits with status 2.

    SIGINT and SIGTERM stop the run as Ctrl-C does (status 130), even when the
    script was started in the background, where SIGINT comes ignored.
    """
    return run_command(lambda: run(argv), Path(sys.argv[0]).name)
