"""Atomic writes of the records (lapctl._files, used by the report module)."""


def test_atomic_writes_give_the_usual_file_mode(tmp_path):
    import os

    from lapctl._files import atomic_write_file, atomic_write_text

    umask = os.umask(0o022)
    try:
        atomic_write_text(tmp_path / "a.md", "hello")
        atomic_write_file(tmp_path / "b.bin", lambda fh: fh.write(b"\x00\x01"))
    finally:
        os.umask(umask)
    assert (tmp_path / "a.md").read_text() == "hello"
    assert (tmp_path / "b.bin").read_bytes() == b"\x00\x01"
    assert {(tmp_path / n).stat().st_mode & 0o777 for n in ("a.md", "b.bin")} == {0o644}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.md", "b.bin"]  # no temp file left


def test_plots_are_written_whole_with_the_usual_mode(tmp_path):
    import os

    import pytest

    from lapctl.evaluation import report

    class Fig:
        def __init__(self, fail: bool) -> None:
            self.fail = fail

        def savefig(self, fh, format, dpi):  # noqa: A002 - matplotlib's keyword
            assert format == "png"
            fh.write(b"\x89PNG half")
            if self.fail:
                raise RuntimeError("renderer died")

    umask = os.umask(0o022)
    try:
        report._save(Fig(fail=False), tmp_path / "ok.png")
        (tmp_path / "old.png").write_bytes(b"old")
        with pytest.raises(RuntimeError, match="renderer died"):
            report._save(Fig(fail=True), tmp_path / "old.png")
    finally:
        os.umask(umask)
    assert (tmp_path / "ok.png").stat().st_mode & 0o777 == 0o644
    assert (tmp_path / "old.png").read_bytes() == b"old"  # the previous plot is untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ok.png", "old.png"]


def test_the_file_mode_follows_the_umask_and_leaves_it_alone(tmp_path, monkeypatch):
    import builtins
    import os

    from lapctl._files import atomic_write_file, new_file_mode

    old = os.umask(0o027)
    try:
        assert new_file_mode() == 0o640
        assert os.umask(0o027) == 0o027  # read, not changed
        atomic_write_file(tmp_path / "m.bin", lambda fh: fh.write(b"x"))
        # where /proc cannot be read the umask is set and restored instead
        real_open = builtins.open

        def no_proc(path, *a, **k):
            if str(path).startswith("/proc/"):
                raise OSError("no /proc here")
            return real_open(path, *a, **k)

        monkeypatch.setattr(builtins, "open", no_proc)
        assert new_file_mode() == 0o640 and os.umask(0o027) == 0o027
    finally:
        os.umask(old)
    assert (tmp_path / "m.bin").stat().st_mode & 0o777 == 0o640


def test_a_file_that_cannot_be_made_is_named_in_the_error_not_its_temporary(tmp_path):
    import errno

    import pytest

    from lapctl._files import atomic_write_text
    from lapctl._signals import os_error_text

    target = tmp_path / "missing" / "a.md"  # the folder is not there
    with pytest.raises(OSError) as info:
        atomic_write_text(target, "hello")
    assert info.value.errno == errno.ENOENT and info.value.filename == str(target)
    assert os_error_text(info.value) == f"{target}: No such file or directory (ENOENT)"
