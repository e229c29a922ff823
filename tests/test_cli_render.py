import imageio.v3 as iio
import pytest

from lapctl.cli import main


def test_render_gif(tmp_path, capsys):
    out = tmp_path / "new" / "ep.gif"  # a missing folder is made
    args = ["--controller", "ibvs-oracle", "--scenario", "A", "--image-size", "64", "--scale", "1"]
    code = main(["render", *args, "--seed", "2", "--out", str(out)])
    assert code == 0
    frames = iio.imread(out, index=None)
    assert frames.shape[0] >= 2 and frames.shape[1:3] == (64, 64)
    assert "success=True" in capsys.readouterr().out
    assert list(out.parent.iterdir()) == [out]  # no temporary left behind


def test_render_mp4(tmp_path):
    out = tmp_path / "ep.mp4"
    args = ["--controller", "random", "--task", "track", "--trajectory", "line", "--fps", "120"]
    assert main(["render", *args, "--image-size", "32", "--scale", "2", "--out", str(out)]) == 0
    assert out.stat().st_size > 1000  # (120 fps: only a GIF is limited to 100)


@pytest.mark.parametrize(
    "args",
    [
        ["--out", "x.avi"],
        ["--controller", "nope"],
        ["--scale", "0"],
        ["--scale", "33"],  # 128 px x 33 > 4096
        ["--image-size", "512", "--scale", "9"],
        ["--fps", "nan"],
        ["--fps", "inf"],
        ["--fps", "0"],
        ["--fps", "101"],
        ["--fps", "1001", "--out", "OUTDIR/e.mp4"],
        ["--controller", "ibvs-gated", "--task", "recover"],
    ],
)
def test_render_bad_input(tmp_path, args, capsys):
    argv = ["render", "--out", str(tmp_path / "new" / "e.gif"), *args]
    if "--out" in args:
        argv = ["render", *(a.replace("OUTDIR", str(tmp_path / "new")) for a in args)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "error" in err and "Traceback" not in err
    assert not (tmp_path / "new").exists()  # nothing made, not even the missing folder
