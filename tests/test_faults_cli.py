"""Faults while the commands run: one clear error (exit status 2), nothing lost (issue 26).

A cluster that does not answer, a file that cannot be replaced, a full disk, a
worker killed by a signal, a journal with a wrongly typed field, and arguments
that contradict each other.
"""

import errno
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

import lapctl._files
from lapctl.cli import main
from lapctl.errors import ConfigurationError
from lapctl.evaluation.backends import probe_cluster, run_tasks

BENCH = [sys.executable, "-m", "lapctl.cli", "bench"]
# a cheap run: 3 batches of 2 recovery episodes, small frames, no plots
CHEAP = ["--controllers", "random", "--tasks", "recover", "--scenarios", "A", "--image-size", "32"]
CHEAP += ["--episodes", "6", "--batch-size", "2", "--workers", "1", "--no-plots", "--quiet"]


def _strip(cells):  # timings differ run to run; everything else must be identical
    return [{k: v for k, v in c.items() if not k.endswith("_ms")} for c in cells]


def _results(out):
    return _strip(json.loads((Path(out) / "results.json").read_text()))


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The records of one uninterrupted cheap run."""
    out = tmp_path_factory.mktemp("whole")
    assert main(["bench", *CHEAP, "--out", str(out)]) == 0
    return _results(out)


# ---------------------------------------------------------------- a cluster that does not answer


def test_a_closed_ray_port_is_refused_at_once_naming_the_address(tmp_path, capsys):
    pytest.importorskip("ray")
    out = tmp_path / "out"
    argv = ["bench", *CHEAP, "--backend", "ray", "--address", "127.0.0.1:1"]
    t0 = time.monotonic()
    assert main([*argv, "--connect-timeout", "2", "--out", str(out)]) == 2
    assert time.monotonic() - t0 < 10  # Ray alone retried for more than six minutes
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot reach the Ray cluster at 127.0.0.1:1" in err[0]
    assert "connection refused" in err[0]
    assert not out.exists()  # refused before --out was made


def test_a_port_that_answers_but_is_no_ray_cluster_fails_in_bounded_time(tmp_path):
    """Ray's own waits are bounded too (set before Ray is imported: a fresh process)."""
    pytest.importorskip("ray")
    env = {**os.environ, "RAY_AUTH_MODE": "disabled"}  # Ray's waits, not a refused token
    with socket.socket() as silent:  # the kernel completes connections; nothing answers
        silent.bind(("127.0.0.1", 0))
        silent.listen(16)
        address = f"127.0.0.1:{silent.getsockname()[1]}"
        argv = [*BENCH, *CHEAP, "--backend", "ray", "--address", address]
        t0 = time.monotonic()
        proc = subprocess.run(
            [*argv, "--connect-timeout", "2", "--out", str(tmp_path / "o")],
            env=env,
            capture_output=True,
            text=True,
            timeout=120,  # Ray alone: 20 attempts of 40 s
        )
        took = time.monotonic() - t0
    assert proc.returncode == 2, proc.stderr
    assert took < 40, took  # 3 waits of 1 s, and Python, lapctl and Ray starting
    assert (
        proc.stderr.strip()
        .splitlines()[-1]
        .startswith(f"lapctl bench: error: cannot connect to the Ray cluster at {address}: ")
    )


def test_the_probe_says_how_long_it_waited(monkeypatch):
    def no_answer(*args, **kwargs):
        raise TimeoutError("timed out")

    monkeypatch.setattr(socket, "create_connection", no_answer)
    with pytest.raises(ConfigurationError, match=r"10\.0\.0\.9:6379 \(no answer within 2 s"):
        probe_cluster("10.0.0.9:6379", timeout=2)
    probe_cluster("auto", timeout=2)  # left to Ray


@pytest.mark.parametrize(
    "extra,needle",
    [
        (["--connect-timeout", "0", "--backend", "ray", "--address", "h:1"], "seconds > 0"),
        (["--connect-timeout", "nan", "--backend", "ray", "--address", "h:1"], "seconds > 0"),
        (["--connect-timeout", "5"], "it needs --address"),
    ],
)
def test_bad_connect_timeouts(extra, needle, tmp_path, capsys):
    assert main(["bench", *CHEAP, *extra, "--out", str(tmp_path / "o")]) == 2
    assert needle in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
    with pytest.raises(ConfigurationError, match="connect_timeout must be"):
        run_tasks(abs, [1], connect_timeout=-1)


# ---------------------------------------------------------------- records that cannot be written


def _failing_replace(exc, name="results.json"):
    real = os.replace

    def replace(src, dst, *args, **kwargs):
        if Path(dst).name == name:
            raise exc(src, dst)
        return real(src, dst, *args, **kwargs)

    return replace


@pytest.mark.parametrize(
    "make,needle",
    [
        (lambda s, d: OSError(errno.ENOSPC, "No space left on device"), "(ENOSPC)"),
        (
            lambda s, d: PermissionError(errno.EACCES, "Permission denied", s, None, d),
            "results.json: Permission denied (EACCES)",
        ),
    ],
    ids=["full-disk", "permission"],
)
def test_records_that_cannot_be_written_keep_the_journal_to_resume(
    make, needle, tmp_path, capsys, monkeypatch, reference
):
    out = tmp_path / "out"
    monkeypatch.setattr(lapctl._files.os, "replace", _failing_replace(make))
    assert main(["bench", *CHEAP, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0], err
    assert f"cannot write the records in {out}" in err[0] and needle in err[0]
    assert "--resume" in err[0] and str(out / "partial.jsonl") in err[0]
    assert (out / "partial.jsonl").read_text().count('"batch"') == 3  # every batch kept
    monkeypatch.undo()  # space freed, permission fixed
    assert main(["bench", *CHEAP, "--out", str(out), "--resume"]) == 0
    assert "resuming: 3 of 3 batches" in capsys.readouterr().err
    assert _results(out) == reference
    assert not (out / "partial.jsonl").exists()


def test_a_folder_in_the_way_of_a_record_is_one_line(tmp_path, capsys, reference):
    out = tmp_path / "out"
    (out / "results.json").mkdir(parents=True)  # as root too: no file mode to rely on
    assert main(["bench", *CHEAP, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{out / 'results.json'}: Is a directory (EISDIR)" in err[0]
    (out / "results.json").rmdir()
    assert main(["bench", *CHEAP, "--out", str(out), "--resume"]) == 0
    assert _results(out) == reference


def test_any_command_reports_a_file_it_cannot_write_in_one_line(tmp_path, capsys):
    out = tmp_path / "ep.gif"
    out.mkdir()  # in the way of the video
    argv = ["render", "--controller", "random", "--image-size", "32", "--scale", "1"]
    assert main([*argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"lapctl render: error: {out}: Is a directory (EISDIR)"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ep.gif"]  # no temporary left


# ---------------------------------------------------------------- a worker killed by a signal


def _workers_of(pid):
    """The pool's worker processes among the children of ``pid`` (not its resource tracker)."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            cmdline = (stat.parent / "cmdline").read_bytes()
        except (OSError, IndexError):
            continue
        if int(fields[1]) == pid and b"spawn_main" in cmdline:
            found.append(int(stat.parent.name))
    return found


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_a_killed_worker_names_the_lost_batch_and_resume_plays_the_rest(tmp_path, reference):
    out = tmp_path / "cut"
    journal = out / "partial.jsonl"
    # the cheap run in batches of one episode on two workers: still going at the kill
    argv = [*BENCH, *CHEAP, "--batch-size", "1", "--workers", "2"]
    proc = subprocess.Popen(
        [*argv, "--out", str(out)],
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            if journal.exists() and journal.read_text().count('"batch"') >= 1:
                break
            time.sleep(0.01)
        workers = _workers_of(proc.pid)
        assert proc.poll() is None and workers, "the run ended before a worker was killed"
        os.kill(workers[0], signal.SIGKILL)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 2, err
    line = err.strip().splitlines()[-1]
    assert "a worker process was killed" in line and "random/recover/A/-" in line, line
    assert "run the same command with --resume to play the rest" in line
    assert str(journal) in line and "Traceback" not in err

    assert main(["bench", *CHEAP, "--batch-size", "1", "--out", str(out), "--resume"]) == 0
    assert _results(out) == reference  # (the batch size changes no episode)


# ---------------------------------------------------------------- a journal with a wrong field


def _cut_journal(tmp_path, monkeypatch):
    """A run cut off after two of its three batches; returns its folder."""
    import lapctl.evaluation.runner as runner

    real, played = runner.run_batch, []

    def cut_after_two(batch):
        if len(played) == 2:
            raise KeyboardInterrupt
        played.append(batch)
        return real(batch)

    monkeypatch.setattr(runner, "run_batch", cut_after_two)
    out = tmp_path / "cut"
    assert main(["bench", *CHEAP, "--out", str(out)]) == 130
    monkeypatch.setattr(runner, "run_batch", real)
    return out


@pytest.mark.parametrize(
    "field,value,needle",
    [
        ("steps", "3", "episode field 'steps' must be an integer, got '3'"),
        ("success", 1, "episode field 'success' must be true or false, got 1"),
        ("center_error_px", "1.5", "episode field 'center_error_px' must be a number"),
        ("seed", 1.0, "episode field 'seed' must be an integer, got 1.0"),
        ("trace_xy", [[0.0, "x"]], "episode field 'trace_xy' must be a list of [x, y]"),
    ],
)
def test_a_wrongly_typed_journal_field_is_refused_before_any_batch_plays(
    field, value, needle, tmp_path, capsys, monkeypatch
):
    import lapctl.evaluation.runner as runner

    out = _cut_journal(tmp_path, monkeypatch)
    journal = out / "partial.jsonl"
    lines = journal.read_text().splitlines()
    n = next(i for i, line in enumerate(lines) if line.startswith('{"batch"'))
    rec = json.loads(lines[n])
    rec["results"][0][field] = value
    lines[n] = json.dumps(rec)
    journal.write_text("\n".join(lines) + "\n")
    capsys.readouterr()

    played = []
    monkeypatch.setattr(runner, "run_batch", lambda b: played.append(b) or (b.index, []))
    assert main(["bench", *CHEAP, "--out", str(out), "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{journal}, line {n + 1}: " in err[0] and needle in err[0], err
    assert played == []  # refused when read, not after the missing batch played
    assert journal.read_text() == "\n".join(lines) + "\n"  # left as it was


# ---------------------------------------------------------------- arguments that contradict


@pytest.mark.parametrize(
    "extra,needle",
    [
        (
            ["--dqn-model", "lapctl/assets/models/dqn_recover.safetensors"],
            "--dqn-model chooses the dqn controller's model, but --controllers random has no dqn",
        ),
        (["--dqn-fine-tuned"], "--dqn-fine-tuned chooses the dqn controller's model"),
        (["--full"], "--full sets the paper's counts"),
        (["--full", "--track-episodes", "3"], "drop --episodes and --track-episodes, or --full"),
        (["--image-size", "0"], "--image-size: width must be an integer in [8, 4096], got 0"),
        (["--image-size", "5000"], "--image-size: width must be an integer in [8, 4096]"),
    ],
)
def test_contradicting_or_bad_arguments_leave_nothing_on_disk(extra, needle, tmp_path, capsys):
    from lapctl.policies.dqn.policy import DEFAULT_MODEL_PATH

    extra = [str(DEFAULT_MODEL_PATH) if e.endswith(".safetensors") else e for e in extra]
    out = tmp_path / "out"
    assert main(["bench", *CHEAP, *extra, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0], err
    assert not out.exists()  # no stray folder, no partial.jsonl


@pytest.mark.parametrize(
    "extra,needle",
    [
        (["--controllers", "random", "--dqn-model", "MODEL"], "--dqn-model chooses the dqn"),
        (["--controllers", "random", "--dqn-models", "a=MODEL"], "--dqn-models chooses the dqn"),
        (["--controllers", "random", "--dqn-fine-tuned"], "neither dqn nor dqn-fine-tuned"),
    ],
)
def test_a_suite_refuses_a_model_without_a_dqn_column(extra, needle, tmp_path, capsys):
    from lapctl.policies.dqn.policy import DEFAULT_MODEL_PATH

    extra = [e.replace("MODEL", str(DEFAULT_MODEL_PATH)) for e in extra]
    out = tmp_path / "out"
    argv = ["bench", "--suite", "scenarios", "--episodes", "1", "--quiet", *extra]
    assert main([*argv, "--out", str(out)]) == 2
    assert needle in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.parametrize("command", ["bench", "eval", "render"])
@pytest.mark.parametrize("empty", ["", "  "])
def test_an_empty_out_is_refused(command, empty, tmp_path, capsys, monkeypatch):
    from lapctl.policies.dqn.policy import DEFAULT_MODEL_PATH

    monkeypatch.chdir(tmp_path)  # where an empty name would write
    argv = {
        "bench": ["bench", *CHEAP],
        "eval": ["eval", str(DEFAULT_MODEL_PATH), "--episodes", "1", "--quiet"],
        "render": ["render", "--controller", "random", "--image-size", "32"],
    }[command]
    assert main([*argv, "--out", empty]) == 2
    assert "--out must name a" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []
