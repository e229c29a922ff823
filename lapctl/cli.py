"""The ``lapctl`` command: ``bench``, ``train``, ``eval``, ``track``, ``render``, ``export``.

Each sub-command lives in ``lapctl/commands/<name>.py`` with two functions,
``add_parser(subparsers)`` and ``run(args) -> int``; this module only wires them.
Errors of lapctl print one clear line and exit with status 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from lapctl import __version__
from lapctl.errors import LapctlError

__all__ = ["main", "COMMANDS"]

COMMANDS: tuple[str, ...] = ("bench", "train", "eval", "track", "render", "export")


def _build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="lapctl", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"lapctl {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMANDS:
        try:
            module = importlib.import_module(f"lapctl.commands.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"lapctl.commands.{name}":
                continue  # sub-command not part of this build
            raise
        module.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``lapctl`` console script; returns the exit status."""
    parser = _build_parser()
    args = parser.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)  # the command, for the records
    from lapctl._signals import stop_on_signals

    try:
        # kill -INT / -TERM stop a run as Ctrl-C does (exit status 130)
        with stop_on_signals():
            return int(args.func(args))
    except LapctlError as exc:
        print(f"lapctl {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"lapctl {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
