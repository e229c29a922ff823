"""Atomic writes of the report module."""


def test_atomic_writes_give_the_usual_file_mode(tmp_path):
    import os

    from lapctl.evaluation.report import atomic_write_bytes, atomic_write_text

    umask = os.umask(0o022)
    try:
        atomic_write_text(tmp_path / "a.md", "hello")
        atomic_write_bytes(tmp_path / "b.bin", b"\x00\x01")
    finally:
        os.umask(umask)
    assert (tmp_path / "a.md").read_text() == "hello"
    assert (tmp_path / "b.bin").read_bytes() == b"\x00\x01"
    assert {(tmp_path / n).stat().st_mode & 0o777 for n in ("a.md", "b.bin")} == {0o644}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.md", "b.bin"]  # no temp file left
