"""The ``lapctl`` command: ``bench``, ``train``, ``eval``, ``track``, ``render``, ``export``, ``run``.

Each sub-command is ``lapctl/commands/<name>.py`` with ``add_parser(subparsers)`` and
``run(args) -> int``; the flags several share are checked in ``lapctl/commands/_options.py``.
Errors of lapctl print one clear line and exit with status 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from lapctl import __version__

__all__ = ["main", "COMMANDS"]

COMMANDS: tuple[str, ...] = ("bench", "train", "eval", "track", "render", "export", "run")


def _build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="lapctl", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"lapctl {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(f"lapctl.commands.{name}").add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``lapctl`` console script; returns the exit status."""
    parser = _build_parser()
    args = parser.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)  # the command, for the records
    from lapctl._signals import run_command

    # kill -INT / -TERM stop a run as Ctrl-C does (exit status 130)
    return run_command(lambda: args.func(args), f"lapctl {args.command}")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
