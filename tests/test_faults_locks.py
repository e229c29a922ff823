"""Faults around a run's folder (issue 26): one writer per folder, torn logs, orphans, bounds.

The concurrency and kill cases run real ``lapctl`` processes with bounded
waits; training is tiny (the real env at 32 px, episodes of one or two steps).
"""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from lapctl._files import lock_folder, locked_folder
from lapctl.cli import main
from lapctl.errors import CheckpointError, ConfigurationError, LapctlWarning
from lapctl.policies.dqn.checkpoint import load_training_state
from lapctl.policies.dqn.curves import load_training_log, read_log_rows
from lapctl.policies.dqn.trainer import read_log
from lapctl.vision.synthetic import degrade, draw_ellipse, tissue_background

TINY = ["--preset", "paper", "--max-steps", "2", "--threads", "1", "--no-progress"]
TINY += ["--set", "image_size=32", "--set", "replay_capacity=64"]
RESUME = ["--resume", "--threads", "1", "--no-progress"]  # (a resume keeps the settings)
BUSY = "another run is writing to"
WAIT_S = 90.0  # the longest a subprocess may take to reach a state (a loaded 2-core machine)


def _lapctl(*args: str, **kwargs) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "lapctl.cli", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kwargs,
    )


def _wait_for(what, proc: subprocess.Popen, timeout: float = WAIT_S) -> None:
    """Poll ``what()`` until true; fail (and show the process's output) if it exits or times out."""
    end = time.monotonic() + timeout
    while not what():
        if proc.poll() is not None:
            out, err = proc.communicate()
            pytest.fail(f"the first run ended early ({proc.returncode}):\n{out}\n{err}")
        if time.monotonic() > end:
            proc.kill()
            pytest.fail(f"the first run did not get there in {timeout} s")
        time.sleep(0.005)


def _logged(path: Path, rows: int = 1):
    return lambda: path.is_file() and path.read_bytes().count(b"\n") > rows


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def _alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie waiting to be reaped does not)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] not in ("Z", "X")
    except OSError:
        return False


def _descendants(pid: int) -> list[int]:
    children: dict[int, list[int]] = {}
    for name in os.listdir("/proc"):
        if name.isdigit():
            try:
                with open(f"/proc/{name}/stat") as fh:
                    ppid = int(fh.read().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                continue
            children.setdefault(ppid, []).append(int(name))
    found, todo = [], [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            found.append(child)
            todo.append(child)
    return found


# ------------------------------------------------------------------ the lock itself
def test_the_folder_lock_is_one_helper_and_refuses_a_second_holder(tmp_path):
    from lapctl.evaluation import journal

    assert journal._lock is lock_folder  # bench's journal uses the same lock
    with locked_folder(tmp_path):
        with pytest.raises(ConfigurationError, match=BUSY):
            lock_folder(tmp_path)
        # another process is refused as well
        code = f"from lapctl._files import lock_folder; lock_folder({str(tmp_path)!r})"
        done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
        assert done.returncode == 1 and BUSY in done.stderr
    os.close(lock_folder(tmp_path))  # released with the block
    with pytest.raises(ConfigurationError, match="cannot open the output folder"):
        lock_folder(tmp_path / "missing")


def test_a_file_system_without_locks_gives_a_warning_not_a_refusal(tmp_path, monkeypatch):
    import errno
    import fcntl

    def no_locks(fd, op):
        raise OSError(errno.ENOLCK, "No locks available")

    monkeypatch.setattr(fcntl, "flock", no_locks)
    with pytest.warns(LapctlWarning, match="cannot lock .*No locks available"):
        fd = lock_folder(tmp_path)
    os.close(fd)


# ------------------------------------------------------------------ item 1: train and track
def test_a_second_train_into_a_running_folder_is_refused_and_changes_nothing(tmp_path, capsys):
    out = tmp_path / "run"
    first = _lapctl("train", *TINY, "--episodes", "400", "--seed", "0", "--out", str(out))
    try:
        _wait_for(_logged(out / "log.csv"), first)  # it trains, no checkpoint yet
        first.send_signal(signal.SIGSTOP)  # hold it there: it keeps the folder meanwhile
        before = _snapshot(out)
        assert "checkpoint.pt" not in before
        second = [*TINY, "--episodes", "2", "--out", str(out)]
        for argv in (
            ["train", *second, "--seed", "1"],
            ["train", *second, "--seed", "1", "--checkpoint-every", "1"],
            ["train", *RESUME, "--episodes", "2", "--out", str(out)],
        ):
            assert main(argv) == 2
            err = capsys.readouterr().err.strip().splitlines()
            assert len(err) == 1 and f"{BUSY} {out}" in err[0], err
            assert _snapshot(out) == before  # the first's files untouched
        first.send_signal(signal.SIGCONT)
        first.send_signal(signal.SIGTERM)
        first.communicate(timeout=WAIT_S)
    finally:
        first.kill()
        first.wait()
    assert json.loads((out / "config.json").read_text())["seed"] == 0
    episodes = [int(r["episode"]) for r in read_log(out / "log.csv")]
    assert episodes == list(range(1, len(episodes) + 1))  # one run's rows, in order


def _frames(folder: Path, n: int) -> Path:
    rng = np.random.default_rng(0)
    bg = tissue_background((64, 64), rng, textured=True)
    folder.mkdir()
    for k in range(n):
        frame = degrade(draw_ellipse(bg, (24.0 + (k % 16), 30.0), 10.0, 7.0, 0.1), rng)
        cv2.imwrite(str(folder / f"f{k:04d}.png"), cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    return folder


def test_a_second_track_into_a_running_folder_is_refused(tmp_path, capsys):
    video = _frames(tmp_path / "frames", 1000)  # about a second of tracking: time to catch it
    out = tmp_path / "out"
    first = _lapctl("track", str(video), "--out", str(out), "--no-progress")
    try:
        _wait_for(lambda: any(out.glob(".track.csv.*")), first)  # it writes its table
        first.send_signal(signal.SIGSTOP)
        assert first.poll() is None, "the first track ended before it could be held"
        before = _snapshot(out)
        assert main(["track", str(video), "--out", str(out), "--no-progress", "--no-video"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"{BUSY} {out}" in err[0], err
        assert _snapshot(out) == before
        first.send_signal(signal.SIGCONT)
        stdout, stderr = first.communicate(timeout=WAIT_S)
    finally:
        first.kill()
        first.wait()
    assert first.returncode == 0, stderr
    lines = (out / "track.csv").read_text().splitlines()
    assert [int(line.split(",")[0]) for line in lines[1:]] == list(range(1000))
    assert sorted(p.name for p in out.iterdir()) == ["annotated.mp4", "track.csv"]


# ------------------------------------------------------------------ item 3: --seeds, kill, resume
def test_killed_seeds_run_takes_its_workers_and_a_resume_waits_for_them(tmp_path, capsys):
    out = tmp_path / "seeds"
    seeds = ["--seeds", "1,2", "--workers", "2", "--out", str(out)]
    first = _lapctl("train", *TINY, *seeds, "--episodes", "1000", "--checkpoint-every", "1")
    workers: list[int] = []
    try:
        ready = [out / f"seed_{s}" / "checkpoint.pt" for s in (1, 2)]
        _wait_for(lambda: all(p.is_file() for p in ready), first)
        # while it trains, a resume of the run or of one seed is refused
        assert main(["train", *RESUME, *seeds, "--episodes", "1"]) == 2
        assert f"{BUSY} {out}" in capsys.readouterr().err
        one = ["--episodes", "1", "--out", str(ready[0].parent)]
        assert main(["train", *RESUME, *one]) == 2
        assert f"{BUSY} {ready[0].parent}" in capsys.readouterr().err
        assert not any((out / f"seed_{s}" / "model.safetensors").exists() for s in (1, 2))
        workers += _descendants(first.pid)
        assert len(workers) >= 2, workers
        first.send_signal(signal.SIGKILL)
        first.wait(timeout=WAIT_S)
        end = time.monotonic() + 10.0
        while any(_alive(p) for p in workers) and time.monotonic() < end:
            time.sleep(0.05)
        assert not [p for p in workers if _alive(p)], "workers outlived their parent"
    finally:
        first.kill()
        first.wait()
        for pid in workers:  # (a failed test: leave no process behind)
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)
    at = {s: load_training_state(out / f"seed_{s}" / "checkpoint.pt")["counters"]["episode"]
          for s in (1, 2)}  # fmt: skip
    total = max(at.values()) + 1
    capsys.readouterr()
    assert main(["train", *RESUME, *seeds, "--episodes", str(total)]) == 0
    for s in (1, 2):  # one row per episode, whatever the kill left after the checkpoint
        episodes = [int(r["episode"]) for r in read_log(out / f"seed_{s}" / "log.csv")]
        assert episodes == list(range(1, total + 1))


# ------------------------------------------------------------------ item 2: torn log lines
@pytest.fixture(scope="module")
def ten_episodes(tmp_path_factory):
    out = tmp_path_factory.mktemp("ten") / "run"
    assert main(["train", *TINY, "--episodes", "10", "--seed", "3", "--out", str(out)]) == 0
    return out


def _resume_copy(run: Path, tmp_path: Path, tail: bytes, name: str) -> Path:
    out = tmp_path / name
    shutil.copytree(run, out)
    with open(out / "log.csv", "ab") as fh:
        fh.write(tail)
    return out


@pytest.mark.parametrize(
    "tail, why",
    [
        (b"1", "no newline"),  # episode 11's row cut after its first character
        (b"11,A,1,16,-3.0,0,0.0,-2.7", "no newline"),  # cut in the middle
        (b"\x00\x00\x00\x00\x00\x00\n", "fields where the header names"),  # garbage of a crash
        (b"11,A,1,16,x,0,0.0,-2.7,nan,nan,nan,0.1,9.0,0.2\n", "return 'x' is not a number"),
    ],
)
def test_a_torn_last_log_line_is_dropped_on_resume_with_a_warning(
    ten_episodes, tmp_path, capsys, tail, why
):
    out = _resume_copy(ten_episodes, tmp_path, tail, "torn")
    with pytest.warns(LapctlWarning, match=f"line 12: the last line is torn or garbage.*{why}"):
        assert main(["train", *RESUME, "--episodes", "12", "--out", str(out)]) == 0
    rows = read_log(out / "log.csv")
    assert [int(r["episode"]) for r in rows] == list(range(1, 13))
    assert all(None not in r.values() and "" not in r.values() for r in rows)
    assert load_training_log(out).episodes.tolist() == list(range(1, 13))


def test_garbage_before_the_last_log_line_is_a_clear_error(ten_episodes, tmp_path, capsys):
    out = tmp_path / "bad"
    shutil.copytree(ten_episodes, out)
    lines = (out / "log.csv").read_bytes().split(b"\n")
    lines[4] = b"garbage"  # episode 4's row
    (out / "log.csv").write_bytes(b"\n".join(lines))
    before = _snapshot(out)
    assert main(["train", *RESUME, "--episodes", "12", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "log.csv, line 5: 1 fields where the header names 14" in err[0], err
    assert "damaged before its last line" in err[0]
    assert _snapshot(out) == before  # nothing rewritten
    with pytest.raises(CheckpointError, match="line 5"):
        read_log_rows(out / "log.csv", CheckpointError)
    with pytest.raises(ConfigurationError, match="line 5"):
        load_training_log(out)
    # rows out of sequence (two runs' rows mixed) are damage too
    lines[4] = lines[3]
    (out / "log.csv").write_bytes(b"\n".join(lines))
    assert main(["train", *RESUME, "--episodes", "12", "--out", str(out)]) == 2
    assert "line 5: episode 3 where episode 4 comes next" in capsys.readouterr().err


def test_a_log_that_lost_rows_the_checkpoint_counts_is_refused(ten_episodes, tmp_path, capsys):
    out = tmp_path / "short"
    shutil.copytree(ten_episodes, out)
    lines = (out / "log.csv").read_text().splitlines(keepends=True)
    (out / "log.csv").write_text("".join(lines[:-2]))  # episodes 1 to 8 of 10
    assert main(["train", *RESUME, "--episodes", "12", "--out", str(out)]) == 2
    assert "logs 8 episodes" in capsys.readouterr().err


# ------------------------------------------------------------------ item 4: bounds and --out ""
def test_episode_counts_and_an_empty_out_are_refused(tmp_path):
    """In a subprocess with a time limit: before the bound, the huge counts trained for hours."""
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    video = _frames(tmp_path / "frames", 2)
    script = f"""
import sys
from lapctl.cli import main
tiny = {TINY!r}
for argv in (
    ["train", *tiny, "--episodes", "99999999999999999999", "--out", "big1"],
    ["train", *tiny, "--episodes", "1000001", "--out", "big2"],
    ["train", *tiny, "--set", "episodes=1000000000", "--out", "big3"],
    ["train", *tiny, "--seeds", "1,2", "--episodes", "1000000000", "--out", "big4"],
    ["train", *tiny, "--episodes", "1", "--out", ""],
    ["train", *tiny, "--episodes", "1", "--seeds", "1", "--out", ""],
    ["track", {str(video)!r}, "--no-progress", "--out", ""],
):
    print("rc", main(argv), flush=True)
    print("@@", file=sys.stderr, flush=True)
"""
    done = subprocess.run(
        [sys.executable, "-c", script], cwd=cwd, capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["rc", "2"] * 7, done.stdout
    errs = [e.strip() for e in done.stderr.split("@@")[:-1]]
    for err in errs[:2]:
        assert err.startswith("lapctl train: error: --episodes must be in [1, 1000000]"), err
    for err in errs[2:4]:
        assert "episodes must be in [1, 1000000]" in err, err
    assert errs[4:] == [
        'lapctl train: error: --out must name a folder, got ""',
        'lapctl train: error: --out must name a folder, got ""',
        'lapctl track: error: --out must name a folder, got ""',
    ]
    assert not list(cwd.iterdir())  # nothing written, in the working folder least of all
