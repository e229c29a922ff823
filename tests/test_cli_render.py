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


def test_render_mp4(tmp_path, capsys):
    import cv2

    out = tmp_path / "ep.mp4"
    args = ["--controller", "random", "--task", "track", "--trajectory", "line", "--fps", "120"]
    assert main(["render", *args, "--image-size", "32", "--scale", "2", "--out", str(out)]) == 0
    steps = int(capsys.readouterr().out.split(": ")[1].split()[0])
    video = cv2.VideoCapture(str(out))  # its frames were written as they came: all of them
    count, width = video.get(cv2.CAP_PROP_FRAME_COUNT), video.get(cv2.CAP_PROP_FRAME_WIDTH)
    assert (count, width, video.get(cv2.CAP_PROP_FPS)) == (steps + 1, 64, 120)
    assert list(tmp_path.iterdir()) == [out]  # no temporary left behind


def test_render_failing_episode_leaves_no_video(tmp_path, monkeypatch):
    from lapctl.sim import envs

    def broken(self, action):
        raise envs.SimulationError("the simulator failed")

    monkeypatch.setattr(envs.LapRecoverEnv, "step", broken)
    for name in ("ep.mp4", "ep.gif"):
        argv = ["render", "--controller", "random", "--image-size", "32", "--scale", "1"]
        assert main([*argv, "--out", str(tmp_path / name)]) == 2
    assert list(tmp_path.iterdir()) == []  # neither the video nor its temporary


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
        # 151 frames of 4096 px would be 7.6 GB in memory before the GIF is encoded
        ["--task", "track", "--image-size", "512", "--scale", "8"],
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
