import csv
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from lapctl.cli import main
from lapctl.vision.synthetic import degrade, draw_ellipse, draw_instrument, tissue_background


def _frames(n: int = 12) -> tuple[list[np.ndarray], list[tuple[float, float]]]:
    rng = np.random.default_rng(0)
    bg = tissue_background((96, 96), rng, textured=True)
    frames, centres = [], []
    for k in range(n):
        c = (30.0 + 3.0 * k, 40.0 + 1.5 * k)
        frames.append(degrade(draw_ellipse(bg, c, 14.0, 9.0, 0.1 * k), rng, noise_std=3.0))
        centres.append(c)
    if n > 7:
        frames[7] = degrade(bg, rng, noise_std=3.0)  # the marker is hidden in one frame
    return frames, centres


def _write_folder(path: Path, frames: list[np.ndarray]) -> None:
    path.mkdir()
    for i, f in enumerate(frames):
        cv2.imwrite(str(path / f"frame_{i:04d}.png"), cv2.cvtColor(f, cv2.COLOR_RGB2BGR))


def _read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_track_folder_of_frames(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    frames, centres = _frames()
    _write_folder(tmp_path / "frames", frames)
    out = tmp_path / "out"
    assert main(["track", str(tmp_path / "frames"), "--out", str(out)]) == 0
    rows = _read_csv(out / "track.csv")
    assert len(rows) == len(frames)
    assert [r["found"] for r in rows] == ["1"] * 7 + ["0"] + ["1"] * 4
    for r, c in zip(rows, centres, strict=True):
        if r["found"] == "1":
            assert math.hypot(float(r["u_px"]) - c[0], float(r["v_px"]) - c[1]) < 1.0
    cap = cv2.VideoCapture(str(out / "annotated.mp4"))
    count = 0
    while cap.read()[0]:
        count += 1
    assert count == len(frames)
    assert not list(out.glob(".*"))  # no temporary file left
    captured = capsys.readouterr()
    assert "tracked 12 frames" in captured.out
    assert "frame" in captured.err  # the tqdm progress bar


def test_track_mp4_and_roi(tmp_path: Path) -> None:
    frames, centres = _frames(8)
    video = tmp_path / "in.avi"  # MJPG avi: lossless enough, always available
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter.fourcc(*"MJPG"), 10.0, (96, 96))
    assert writer.isOpened()
    for f in frames:
        writer.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    writer.release()
    out = tmp_path / "out"
    code = main(
        [
            "track",
            str(video),
            "--out",
            str(out),
            "--roi",
            "20,30,20,20",
            "--no-progress",
            "--no-video",
        ]
    )
    assert code == 0
    rows = _read_csv(out / "track.csv")
    assert len(rows) == 8 and rows[0]["found"] == "1"
    assert (
        math.hypot(float(rows[0]["u_px"]) - centres[0][0], float(rows[0]["v_px"]) - centres[0][1])
        < 1.5
    )
    assert not (out / "annotated.mp4").exists()


def test_track_markerless(tmp_path: Path) -> None:
    bg = tissue_background((96, 96), np.random.default_rng(1))
    frames = [
        draw_instrument(bg, (40.0 + k, 50.0), -2.2, jaw_length_px=12, width_px=4, marker=False)[0]
        for k in range(5)
    ]
    _write_folder(tmp_path / "c", frames)
    out = tmp_path / "out"
    assert (
        main(["track", str(tmp_path / "c"), "--out", str(out), "--markerless", "--no-video"]) == 0
    )
    assert all(r["found"] == "1" for r in _read_csv(out / "track.csv"))


@pytest.mark.parametrize(
    "argv",
    [
        ["track", "/nonexistent/video.mp4"],
        ["track", "{empty}"],
        ["track", "{frames}", "--roi", "1,2,3"],
        ["track", "{frames}", "--roi", "500,500,4,4"],
        ["track", "{frames}", "--tip-region"],
        ["track", "{frames}", "--fps", "-1"],
        ["track", "{garbage}"],
    ],
)
def test_track_bad_input_exits_2(
    tmp_path: Path, argv: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "empty").mkdir()
    _write_folder(tmp_path / "frames", _frames(2)[0])
    (tmp_path / "garbage.mp4").write_bytes(b"not a video")
    argv = [
        a.format(
            empty=tmp_path / "empty", frames=tmp_path / "frames", garbage=tmp_path / "garbage.mp4"
        )
        for a in argv
    ]
    out = tmp_path / "out"
    assert main([*argv, "--out", str(out), "--no-progress"]) == 2
    assert "lapctl track: error:" in capsys.readouterr().err
    assert not (out / "track.csv").exists()
