"""Make a long command stoppable by SIGINT and SIGTERM, as by Ctrl-C (internal).

A command started in the background ignores SIGINT; :func:`stop_on_signals` turns
both signals into ``KeyboardInterrupt`` and :func:`run_command` that into exit status
130, and an error into one line and exit status 2.
"""

from __future__ import annotations

import contextlib
import errno
import re
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from typing import Any

from lapctl.errors import LapctlError

__all__ = ["stop_on_signals", "run_command", "os_error_text"]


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


def os_error_text(exc: OSError) -> str:
    """One line for a failed file operation: the path and the cause.

    The cause is the first failure of the chain (cleaning up after a full
    disk fails again, with less to say), the path the first one named, a
    rename's target before its source.

    >>> os_error_text(OSError(errno.ENOSPC, "No space left on device", "out/a.json"))
    'out/a.json: No space left on device (ENOSPC)'
    >>> os_error_text(PermissionError(errno.EACCES, "Permission denied", "out/.a~", None, "out/a"))
    'out/a: Permission denied (EACCES)'
    """
    chain: list[BaseException] = []
    e: BaseException | None = exc
    while e is not None and all(e is not c for c in chain):
        chain.append(e)
        e = e.__cause__ or e.__context__
    errors = [e for e in chain if isinstance(e, OSError)]
    root = next((e for e in reversed(errors) if e.errno), exc)
    path = next((p for e in errors for p in (e.filename2, e.filename) if p is not None), None)
    reason = root.strerror or str(root) or type(root).__name__
    code = errno.errorcode.get(root.errno) if root.errno else None
    text = f"{reason} ({code})" if code else reason
    return f"{path}: {text}" if path is not None else text


def run_command(run: Callable[[], Any], prog: str) -> int:
    """``run()``'s exit status; an error is one line on stderr (status 2), a stop 130.

    An ``OSError`` prints :func:`os_error_text`; ``run`` runs under
    :func:`stop_on_signals`; ``prog`` begins the lines.
    """
    try:
        with stop_on_signals():
            return int(run())
    except LapctlError as exc:
        # one line, even where the message quotes a dependency's own several lines
        one_line = re.sub(r"\s*\n\s*", " ", str(exc)).strip()
        print(f"{prog}: error: {one_line}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"{prog}: error: {os_error_text(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
