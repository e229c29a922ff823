"""Make a long command stoppable by SIGINT and SIGTERM, as by Ctrl-C (internal).

A command started in the background inherits SIGINT as ignored, and SIGTERM
ends it without a clean stop; :func:`stop_on_signals` turns both into
``KeyboardInterrupt``, and :func:`run_command` turns that into exit status 130.
"""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from typing import Any

from lapctl.errors import LapctlError

__all__ = ["stop_on_signals", "run_command"]


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(f"stopped by signal {signal.Signals(signum).name}")


@contextlib.contextmanager
def stop_on_signals() -> Iterator[None]:
    """Within the block SIGINT and SIGTERM raise ``KeyboardInterrupt``.

    The previous handlers come back when the block ends. Outside the main
    thread (where Python cannot set handlers) nothing changes.

    >>> import signal
    >>> before = signal.getsignal(signal.SIGTERM)
    >>> with stop_on_signals():
    ...     signal.getsignal(signal.SIGTERM) is _interrupt
    True
    >>> signal.getsignal(signal.SIGTERM) is before
    True
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old_int = signal.signal(signal.SIGINT, signal.default_int_handler)
    old_term = signal.signal(signal.SIGTERM, _interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old_int)
        signal.signal(signal.SIGTERM, old_term)


def run_command(run: Callable[[], Any], prog: str) -> int:
    """``run()``'s exit status; a lapctl error is one line on stderr (status 2), a stop 130.

    ``run`` runs under :func:`stop_on_signals`; ``prog`` begins the lines.
    """
    try:
        with stop_on_signals():
            return int(run())
    except LapctlError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
