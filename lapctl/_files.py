"""Writing files and folders whole or not at all, and locking a run's folder (internal).

A file goes to a temporary name beside its target, is synced and renamed over
it, so a crash leaves the old file or the new one, never half of one.
"""

from __future__ import annotations

import abc
import contextlib
import errno
import os
import shutil
import tempfile
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from types import TracebackType
from typing import IO, TypeVar

from lapctl.errors import ConfigurationError, LapctlWarning

__all__ = [
    "WholeOrNothing",
    "new_file_mode",
    "atomic_path",
    "atomic_write_file",
    "atomic_write_text",
    "lock_folder",
    "locked_folder",
    "atomic_directory",
]


def new_file_mode() -> int:
    """The mode a plain ``open(path, "w")`` gives a new file: ``0o666`` less the umask."""
    try:
        with open("/proc/self/status", encoding="ascii", errors="replace") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return 0o666 & ~int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    umask = os.umask(0o077)
    os.umask(umask)
    return 0o666 & ~umask


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str], suffix: str = ".tmp") -> Iterator[Path]:
    """Yield a temporary path (ending in ``suffix``) that becomes ``path`` when the block ends.

    On an exception it is removed and ``path`` is untouched.

    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> with atomic_path(d / "a.txt") as tmp:
    ...     _ = tmp.write_text("hi")
    >>> (d / "a.txt").read_text(), sorted(p.name for p in d.iterdir())
    ('hi', ['a.txt'])
    """
    target = Path(path)
    try:
        fd, name = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=suffix)
    except OSError as exc:  # name the file asked for, not the temporary one
        raise OSError(exc.errno, exc.strerror, str(target)) from None
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        try:
            os.chmod(tmp, new_file_mode())
        except OSError:  # a file system without modes (some network or FUSE mounts)
            pass
        _fsync(tmp)  # on disk before the rename makes it the file
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write_file(
    path: str | os.PathLike[str], write: Callable[[IO[bytes]], object], suffix: str = ".tmp"
) -> Path:
    """Write ``path`` through ``write(fileobj)``, whole or not at all (:func:`atomic_path`).

    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> atomic_write_file(d / "a.txt", lambda fh: fh.write(b"hi")).read_bytes()
    b'hi'
    >>> sorted(p.name for p in d.iterdir())
    ['a.txt']
    """
    with atomic_path(path, suffix) as tmp, open(tmp, "wb") as fh:
        write(fh)
    return Path(path)


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` whole or not at all (:func:`atomic_write_file`)."""
    return atomic_write_file(path, lambda fh: fh.write(text.encode("utf-8")))


def lock_folder(folder: str | os.PathLike[str]) -> int:
    """Hold an exclusive ``flock`` on ``folder``; close the returned descriptor to release it.

    A second lock is refused, in any process; the system drops the lock when the
    process ends. A file system that cannot lock gives a :class:`~lapctl.errors.LapctlWarning`.

    >>> import tempfile
    >>> d = tempfile.mkdtemp()
    >>> fd = lock_folder(d)
    >>> lock_folder(d)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    lapctl.errors.ConfigurationError: another run is writing to ...; wait for it, or write elsewhere
    >>> os.close(fd)
    >>> os.close(lock_folder(d))

    Raises:
        ConfigurationError: When the folder cannot be opened, or another run holds it.
    """
    import fcntl

    try:
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError as exc:
        raise ConfigurationError(
            f"cannot open the output folder {os.fspath(folder)}: {exc.strerror or exc}"
        ) from exc
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as exc:
        if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
            os.close(fd)
            raise ConfigurationError(
                f"another run is writing to {os.fspath(folder)}; wait for it, or write elsewhere"
            ) from None
        warnings.warn(
            f"cannot lock {os.fspath(folder)} ({exc.strerror or exc}): nothing stops a second "
            "run from writing to it at the same time",
            LapctlWarning,
            stacklevel=2,
        )
    return fd


@contextlib.contextmanager
def locked_folder(folder: str | os.PathLike[str]) -> Iterator[Path]:
    """Hold :func:`lock_folder` on ``folder`` within the block (it yields the folder's path).

    >>> import tempfile
    >>> d = tempfile.mkdtemp()
    >>> with locked_folder(d):
    ...     os.close(lock_folder(d))  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    lapctl.errors.ConfigurationError: another run is writing to ...
    >>> with locked_folder(d) as path:
    ...     path == Path(d)
    True
    """
    fd = lock_folder(folder)
    try:
        yield Path(folder)
    finally:
        os.close(fd)


def _fsync(path: str | os.PathLike[str]) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_tree(root: Path) -> None:
    """Sync every file under ``root`` and the folders that hold them."""
    for folder, _, files in os.walk(root):
        for name in files:
            _fsync(os.path.join(folder, name))
        with contextlib.suppress(OSError):  # some file systems cannot sync a folder
            _fsync(folder)


@contextlib.contextmanager
def atomic_directory(path: str | os.PathLike[str], *, overwrite: bool = False) -> Iterator[Path]:
    """Yield a path (not yet created) to build a folder at; it becomes ``path`` at the end.

    An existing ``path`` is replaced (with ``overwrite``) once the new one is
    complete; on an exception everything temporary goes and ``path`` is untouched.

    Raises:
        FileExistsError: ``path`` exists and not ``overwrite`` (before the block).
        FileNotFoundError: The block created no folder.

    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> with atomic_directory(d / "bag") as tmp:
    ...     tmp.mkdir()
    ...     _ = (tmp / "a.txt").write_text("hi")
    >>> sorted(p.name for p in d.iterdir()), (d / "bag" / "a.txt").read_text()
    (['bag'], 'hi')
    """
    target = Path(path)
    if os.path.lexists(target) and not overwrite:
        raise FileExistsError(f"{target} exists already")
    holder = Path(tempfile.mkdtemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp"))
    try:
        tmp = holder / target.name
        yield tmp
        if not tmp.is_dir():
            raise FileNotFoundError(f"the writer of {target} created no folder")
        _fsync_tree(tmp)
        old = holder / ".replaced"
        if not os.path.lexists(target):
            os.replace(tmp, target)
        else:
            os.replace(target, old)  # a folder cannot be renamed over a non-empty one
            try:
                os.replace(tmp, target)
            except BaseException:
                os.replace(old, target)
                raise
    finally:
        shutil.rmtree(holder, ignore_errors=True)


_W = TypeVar("_W", bound="WholeOrNothing")


class WholeOrNothing(abc.ABC):
    """A writer used as a context manager: ``close()`` when the block ends, ``abort()`` on an exception."""

    @abc.abstractmethod
    def close(self) -> object:
        """Finish: the file or folder becomes the target."""

    @abc.abstractmethod
    def abort(self) -> None:
        """Drop what was written; the target is left as it was."""

    def __enter__(self: _W) -> _W:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()
