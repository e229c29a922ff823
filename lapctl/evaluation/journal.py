"""A journal of finished batches, so that a long benchmark run survives a cut-off.

Every finished batch is one synced JSON line of ``partial.jsonl``; a resume
plays only the missing ones (docs: "Long runs: stopping and resuming"). The
first line holds the plan: a resume with other settings is refused. Each start
adds a ``segment`` line (commit, command, start time).

>>> import tempfile
>>> from pathlib import Path
>>> from lapctl.evaluation.cells import Cell
>>> from lapctl.evaluation.episode import EpisodeResult
>>> out = Path(tempfile.mkdtemp())
>>> plan = {"suite": "demo", "episodes": 2}
>>> keys = [BatchKey("", Cell("random", "recover", "A"), None, (s,)) for s in (1, 2)]
>>> keys[0].text
'|random/recover/A/-|None|1'
>>> j = RunJournal.open(out, plan, keys, resume=False, segment={"commit": None})
>>> r = EpisodeResult(1, True, 3, 0.5, 0.01, 1.0, 2, 0.1, 0.0, 1e-4, 0, 0.02, 0.3, 5.0)
>>> j.record(0, [r])
>>> j.close()
>>> again = RunJournal.open(out, plan, keys, resume=True, segment={"commit": None})
>>> sorted(again.done), again.done[0][0] == r, len(again.segments)
([0], True, 2)
>>> again.finish()
>>> (out / JOURNAL_NAME).exists()
False
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
import os
import time
import typing
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

if TYPE_CHECKING:
    from lapctl.evaluation.runner import Batch

from lapctl._files import atomic_write_text
from lapctl._files import lock_folder as _lock
from lapctl.errors import ConfigurationError
from lapctl.evaluation.cells import Cell
from lapctl.evaluation.episode import EpisodeResult

__all__ = [
    "RunJournal",
    "BatchKey",
    "model_digests",
    "UnfinishedRunError",
    "NothingToResumeError",
    "ResumeCommitWarning",
    "JOURNAL_NAME",
    "JOURNAL_VERSION",
]

#: The journal's file name inside the output folder.
JOURNAL_NAME = "partial.jsonl"
#: Bumped when the line format changes; an older journal is refused, not misread.
JOURNAL_VERSION = 1


class UnfinishedRunError(ConfigurationError):
    """The output folder holds an unfinished run (``path``, ``saved`` batches), and no resume."""

    def __init__(self, path: Path, saved: int) -> None:
        super().__init__(
            f"{path.parent} holds an unfinished run ({saved} of its batches are in "
            f"{path.name}): resume it, or remove {path} to start over"
        )
        self.path = path
        self.saved = saved


class NothingToResumeError(ConfigurationError):
    """A resume in ``out_dir``, which holds a finished run and no journal."""

    def __init__(self, out_dir: Path) -> None:
        super().__init__(
            f"nothing to resume: {out_dir} holds a finished run (results.json) and no "
            "unfinished one"
        )
        self.out_dir = out_dir


class ResumeCommitWarning(UserWarning):
    """A run is resumed at another commit than the one it started at (the record lists both)."""


@dataclass(frozen=True)
class BatchKey:
    """The journal's name of a batch: its column (a suite's label, else ``""``), cell, model, seeds."""

    label: str
    cell: Cell
    model: str | None
    seeds: tuple[int, ...]

    @classmethod
    def of(cls, batch: Batch, label: str = "") -> BatchKey:
        """The key of a :class:`~lapctl.evaluation.runner.Batch`."""
        return cls(label, batch.cell, batch.dqn_model, tuple(batch.seeds))

    @property
    def text(self) -> str:
        """The key as the journal file stores it: ``label|cell key|model|seed,seed,...``."""
        return f"{self.label}|{self.cell.key}|{self.model}|{','.join(map(str, self.seeds))}"


def model_digests(models: Any) -> dict[str, str]:
    """SHA-256 of each model file in ``models`` (a path, a mapping of paths, or ``None``)."""
    paths = models.values() if isinstance(models, Mapping) else [models]
    digests = {}
    for p in (str(p) for p in paths if p is not None):
        h = hashlib.sha256()
        try:
            with open(p, "rb") as fh:
                while chunk := fh.read(1 << 20):
                    h.update(chunk)
        except OSError as exc:
            raise ConfigurationError(f"cannot read the model {p}: {exc}") from exc
        digests[p] = h.hexdigest()
    return digests


def _digest(batch_keys: Sequence[BatchKey]) -> str:
    return hashlib.sha256("\n".join(k.text for k in batch_keys).encode()).hexdigest()


def _saved_batches(path: Path) -> int:
    try:
        with path.open("rb") as fh:
            return sum(1 for line in fh if line.startswith(b'{"batch"'))
    except OSError as exc:
        raise ConfigurationError(f"cannot read the run journal {path}: {exc}") from exc


def _is_real(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


#: What a stored episode's fields hold, by :class:`EpisodeResult`'s own annotations.
_KINDS: dict[Any, tuple[str, Any]] = {
    bool: ("true or false", lambda v: isinstance(v, bool)),
    int: ("an integer", lambda v: isinstance(v, int) and not isinstance(v, bool)),
    float: ("a number", _is_real),
    (float, type(None)): ("a number or null", lambda v: v is None or _is_real(v)),
}


@functools.cache
def _field_kinds() -> dict[str, tuple[str, Any]]:
    hints = typing.get_type_hints(EpisodeResult)
    return {  # a union (float | None) by its members
        f.name: _KINDS[kind]
        for f in dataclasses.fields(EpisodeResult)
        if (kind := typing.get_args(hints[f.name]) or hints[f.name]) in _KINDS
    }


def _is_trace(v: Any) -> bool:
    return isinstance(v, list) and all(
        isinstance(p, list) and len(p) == 2 and all(_is_real(c) for c in p) for p in v
    )


def _result(d: Any, where: str) -> EpisodeResult:
    """One stored episode, every field of the type it must have (else refused, naming it)."""
    if not isinstance(d, dict):
        raise ConfigurationError(f"{where}: an episode is not a JSON object")
    fields = dataclasses.fields(EpisodeResult)
    unknown = sorted(set(d) - {f.name for f in fields})
    missing = [f.name for f in fields if f.name not in d and f.default is dataclasses.MISSING]
    if unknown or missing:
        what = "; ".join(
            f"{label} {', '.join(map(repr, names))}"
            for label, names in (("unknown field", unknown), ("missing field", missing))
            if names
        )
        raise ConfigurationError(f"{where}: not an episode record ({what})")
    for name, (kind, ok) in _field_kinds().items():
        if name in d and not ok(d[name]):
            raise ConfigurationError(
                f"{where}: episode field {name!r} must be {kind}, got {d[name]!r}"
            )
    if not _is_trace(d.get("trace_xy", [])):
        raise ConfigurationError(f"{where}: episode field 'trace_xy' must be a list of [x, y]")
    trace = tuple((float(x), float(y)) for x, y in d.get("trace_xy", ()))
    return EpisodeResult(**{**d, "trace_xy": trace})


class RunJournal:
    """The ``partial.jsonl`` of one run: :meth:`open`, :meth:`record` each batch, :meth:`finish`.

    ``done`` holds the batches finished before, by index; ``segments`` one dict
    per start of the run, this one last.
    """

    def __init__(
        self,
        path: Path,
        batch_keys: Sequence[BatchKey],
        done: dict[int, list[EpisodeResult]],
        segments: list[dict[str, Any]],
        fh: IO[str],
        lock: int,
    ) -> None:
        self.path = path
        self._lock = lock
        self._keys = list(batch_keys)
        self.done = done
        self.segments = segments
        self._fh: IO[str] | None = fh
        self._t0 = time.perf_counter()

    # ------------------------------------------------------------ opening
    @classmethod
    def open(
        cls,
        out: str | os.PathLike[str],
        plan: Mapping[str, Any],
        batch_keys: Sequence[BatchKey],
        resume: bool,
        segment: Mapping[str, Any],
    ) -> RunJournal:
        """Start a journal in the folder ``out``, or (``resume``) continue the one there.

        ``plan`` (JSON-ready settings, joined by the digest of ``batch_keys``)
        must match on a resume; ``segment`` is what to record of this start.

        Raises:
            UnfinishedRunError: An unfinished run in ``out`` without ``resume``.
            NothingToResumeError: ``resume`` where a finished run and no journal are.
            ConfigurationError: A journal of other settings or format, a corrupt
                line, a file that cannot be written, a locked ``out``.

        Warns:
            ResumeCommitWarning: The run resumes at another commit than it started.
        """
        out_dir = Path(out)
        path = out_dir / JOURNAL_NAME
        full_plan = {**plan, "batches": len(batch_keys), "batches_sha256": _digest(batch_keys)}
        header = {"journal": JOURNAL_VERSION, "plan": full_plan}
        done: dict[int, list[EpisodeResult]] = {}
        segments: list[dict[str, Any]] = []
        lines: list[str] = []
        lock = _lock(out_dir)
        try:
            if path.exists() and not path.is_file():
                raise ConfigurationError(f"{path} is not a file; remove it")
            saved = _saved_batches(path) if path.exists() else 0
            if saved > 0 and not resume:
                raise UnfinishedRunError(path, saved)
            if saved > 0:
                lines, done, segments = cls._read(path, full_plan, batch_keys)
                first = segments[0].get("commit") if segments else None
                if segments and segment.get("commit") != first:
                    warnings.warn(
                        f"resuming at commit {segment.get('commit')} a run started "
                        f"at {first}; the record lists both",
                        ResumeCommitWarning,
                        stacklevel=2,
                    )
            elif resume and (out_dir / "results.json").exists() and not path.exists():
                raise NothingToResumeError(out_dir)
            # (a journal without a saved batch holds nothing to lose: it is replaced)
            if not lines:
                lines = [json.dumps(header)]
            seg = {**segment, "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
            segments.append(seg)
            lines.append(json.dumps({"segment": seg}))
            try:
                # rewrite what was read (it drops a torn last line), then append
                atomic_write_text(path, "\n".join(lines) + "\n")
                fh = path.open("a", encoding="utf-8")
            except OSError as exc:
                raise ConfigurationError(f"cannot write the run journal {path}: {exc}") from exc
        except BaseException:
            os.close(lock)
            raise
        return cls(path, batch_keys, done, segments, fh, lock)

    @staticmethod
    def _read(
        path: Path, plan: Mapping[str, Any], batch_keys: Sequence[BatchKey]
    ) -> tuple[list[str], dict[int, list[EpisodeResult]], list[dict[str, Any]]]:
        try:
            text = path.read_text(encoding="utf-8", errors="replace")
        except OSError as exc:
            raise ConfigurationError(f"cannot read the run journal {path}: {exc}") from exc
        raw = text.split("\n")
        if raw and raw[-1] == "":
            raw.pop()
        elif raw:
            raw.pop()  # a last line without its newline: torn by the cut-off, dropped
        kept: list[str] = []
        done: dict[int, list[EpisodeResult]] = {}
        segments: list[dict[str, Any]] = []
        for n, line in enumerate(raw, 1):
            where = f"{path}, line {n}"
            try:
                rec = json.loads(line)
            except json.JSONDecodeError as exc:
                raise ConfigurationError(f"{where}: corrupt journal line ({exc.msg})") from exc
            if not isinstance(rec, dict):
                raise ConfigurationError(f"{where}: not a journal record")
            if n == 1:
                if rec.get("journal") != JOURNAL_VERSION or not isinstance(rec.get("plan"), dict):
                    raise ConfigurationError(
                        f"{where}: not a lapctl run journal of version {JOURNAL_VERSION}"
                    )
                old = rec["plan"]
                if old != dict(plan):
                    differ = sorted(k for k in set(old) | set(plan) if old.get(k) != plan.get(k))
                    shown = ", ".join(
                        f"{k}: {old.get(k)!r} there, {plan.get(k)!r} now"
                        for k in differ
                        if k != "batches_sha256"
                    )
                    raise ConfigurationError(
                        f"cannot resume: the unfinished run in {path.parent} has other settings ("
                        + (shown or "the batches differ")
                        + f"); rerun with its settings, or remove {path} to start over"
                    )
            elif "segment" in rec:
                if not isinstance(rec["segment"], dict):
                    raise ConfigurationError(f"{where}: a segment is not a JSON object")
                segments.append({**rec["segment"], "batches": 0})
            elif "batch" in rec:
                index = rec["batch"]
                if (
                    isinstance(index, bool)
                    or not isinstance(index, int)
                    or not 0 <= index < len(batch_keys)
                ):
                    raise ConfigurationError(f"{where}: batch index {index!r} out of range")
                key = batch_keys[index]
                if rec.get("key") != key.text:
                    raise ConfigurationError(f"{where}: batch {index} is not the planned batch")
                results = rec.get("results")
                if not isinstance(results, list):
                    raise ConfigurationError(f"{where}: batch {index} has no results")
                done[index] = [_result(r, where) for r in results]
                if tuple(r.seed for r in done[index]) != key.seeds:
                    raise ConfigurationError(
                        f"{where}: batch {index} holds other episodes than its seeds"
                    )
                t = rec.get("t", 0.0)
                if not _is_real(t) or not math.isfinite(t) or t < 0:
                    raise ConfigurationError(f"{where}: batch {index} has a bad time {t!r}")
                if segments:
                    segments[-1]["wall_s"] = max(float(segments[-1].get("wall_s", 0.0)), t)
                    segments[-1]["batches"] += 1
            else:
                raise ConfigurationError(f"{where}: unknown journal record")
            kept.append(line)
        return kept, done, segments

    # ------------------------------------------------------------ writing
    def record(self, index: int, results: Sequence[EpisodeResult]) -> None:
        """Append batch ``index``'s results (flushed and synced before returning)."""
        if self._fh is None:
            raise ConfigurationError(f"the run journal {self.path} is closed")
        line = json.dumps(
            {
                "batch": index,
                "key": self._keys[index].text,
                "t": round(time.perf_counter() - self._t0, 3),
                "results": [r.to_dict() for r in results],
            }
        )
        try:
            self._fh.write(line + "\n")
            self._fh.flush()
            os.fsync(self._fh.fileno())
        except OSError as exc:
            raise ConfigurationError(
                f"cannot append to the run journal {self.path}: {exc}; the batches saved "
                "before stay there, to resume"
            ) from exc
        self.segments[-1]["batches"] = self.segments[-1].get("batches", 0) + 1

    def record_meta(self) -> dict[str, Any]:
        """The run's ``command``, first ``commit`` and ``wall_s`` for ``meta.json``.

        A resumed run adds ``segments``, and ``commits`` and ``machines`` where its
        starts differ in them (each once, in order).
        """
        segments = self.segment_record()
        meta: dict[str, Any] = {
            "command": segments[0].get("command"),
            "commit": segments[0].get("commit"),
            "wall_s": round(sum(seg["wall_s"] for seg in segments), 3),
        }
        if len(segments) > 1:
            meta["segments"] = segments
            commits = list(dict.fromkeys(seg.get("commit") for seg in segments))
            if len(commits) > 1:
                meta["commits"] = commits
            machines: list[Any] = []
            for seg in segments:
                if seg.get("machine") not in machines:
                    machines.append(seg.get("machine"))
            if len(machines) > 1:
                meta["machines"] = machines
        return meta

    def segment_record(self) -> list[dict[str, Any]]:
        """Every start of the run with its ``wall_s`` (this one's up to now), for the record."""
        now = time.perf_counter() - self._t0
        # an earlier start that saved no batch (it failed, or was stopped at once) is left out
        return [
            {**seg, "wall_s": round(float(seg.get("wall_s", 0.0)), 3)}
            for seg in self.segments[:-1]
            if seg.get("batches", 0) > 0
        ] + [{**self.segments[-1], "wall_s": round(now, 3)}]

    def close(self) -> None:
        """Close the file (the journal stays, for a later resume)."""
        if self._fh is not None:
            self._fh.close()
            self._fh = None
        if self._lock >= 0:
            os.close(self._lock)  # releases the folder's lock
            self._lock = -1

    def finish(self) -> None:
        """Remove the journal and close it: the run is complete and recorded."""
        self.path.unlink(missing_ok=True)  # still under this run's lock
        self.close()
