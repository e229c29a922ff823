"""Regression (issue 26): a reference region without a distinct target is refused.

A colour model learnt from tissue back-projects onto the whole frame, and the
tracker used to "find" a frame-sized ellipse (149 px in a 128 px frame) in every
frame; a region partly outside the frame was clipped without a word.
"""

from __future__ import annotations

import csv
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest

from lapctl.cli import main
from lapctl.errors import LapctlWarning, VisionError
from lapctl.vision import (
    CamShiftTracker,
    InstrumentTipTracker,
    MarkerTracker,
    find_marker,
    instrument_color_model,
    marker_color_model,
)
from lapctl.vision.reference import (
    MAX_COVERAGE,
    MAX_SPILL,
    MIN_FILL,
    MIN_HITS,
    check_reference_region,
    reference_model,
    region_contrast,
)
from lapctl.vision.synthetic import degrade, draw_ellipse, draw_instrument, tissue_background

_N = 128


def _scene(seed: int = 0, marker: bool = True) -> np.ndarray:
    rng = np.random.default_rng(seed)
    bg = tissue_background((_N, _N), rng, textured=True)
    frame = draw_ellipse(bg, (80.0, 60.0), 18.0, 12.0, 0.3) if marker else bg
    return degrade(frame, rng, noise_std=3.0)


def test_marker_region_is_accepted_with_its_measurements() -> None:
    frame = _scene()
    window = find_marker(frame)
    c = check_reference_region(frame, marker_color_model(frame, window), window, "marker")
    assert c.coverage <= MAX_COVERAGE and c.hits >= MIN_HITS
    assert c.fill >= MIN_FILL and c.spill <= MAX_SPILL
    assert c.spill < 0.01 and c.inside > 50 * c.outside
    assert c.peak[0][0] == "hue" and c.peak[1][0] == "saturation"
    # a loose region around the marker is still a distinct target
    loose = (window[0] - 8, window[1] - 8, window[2] + 16, window[3] + 16)
    assert MarkerTracker.from_reference(frame, roi=loose).update(frame).found


@pytest.mark.parametrize("marker", [True, False])
def test_from_reference_on_background_is_refused(marker: bool) -> None:
    frame = _scene(marker=marker)
    with pytest.raises(
        VisionError, match=r"holds no distinct marker.*back-projects onto 9\d\.\d %"
    ):
        MarkerTracker.from_reference(frame, roi=(0, 0, 5, 5))
    with pytest.raises(VisionError, match="holds no distinct marker") as info:
        MarkerTracker.from_reference(frame, roi=(10, 10, 20, 20))
    assert "(10, 10, 20, 20)" in str(info.value) and "128x128" in str(info.value)
    assert "strongest bin: hue" in str(info.value)


def test_background_measurements_fail_the_rule() -> None:
    frame = _scene()
    roi = (10, 10, 20, 20)
    c = region_contrast(frame, marker_color_model(frame, roi), roi)
    assert c.coverage > MAX_COVERAGE
    assert c.spill > 20.0  # most of the frame, in region areas (128**2 / 20**2 = 41)
    assert c.inside < 2.0 * c.outside


def test_specks_and_common_colours_are_refused() -> None:
    frame = np.full((_N, _N, 3), (190, 40, 35), np.uint8)
    frame[5, 5] = frame[7, 9] = (13, 217, 64)  # two green specks in a large region
    with pytest.raises(VisionError, match=r"only 2 of the region's 400 pixels"):
        MarkerTracker.from_reference(frame, roi=(0, 0, 20, 20))
    # green dots all over a tenth of the frame: the region holds one of them
    dots = frame.copy()
    dots[::4, ::4] = (13, 217, 64)
    dots[40:44, 40:44] = (13, 217, 64)
    with pytest.raises(VisionError, match=r"times the region's area outside it"):
        MarkerTracker.from_reference(dots, roi=(40, 40, 4, 4))


def test_a_second_marker_of_the_same_colour_is_allowed() -> None:
    bg = tissue_background((_N, _N), np.random.default_rng(0))
    frame = draw_ellipse(draw_ellipse(bg, (30.0, 30.0), 12.0, 9.0, 0.0), (95.0, 90.0), 12.0, 9.0, 1)
    c = check_reference_region(frame, marker_color_model(frame, (88, 84, 15, 13)), (88, 84, 15, 13))
    assert 0.2 < c.spill <= MAX_SPILL  # the other marker, about the region's size


def test_region_partly_outside_the_frame_is_refused_not_clipped() -> None:
    frame = _scene()
    x, y, w, h = find_marker(frame)
    with pytest.raises(VisionError, match=r"partly outside the 128x128 image.*clipped to"):
        MarkerTracker.from_reference(frame, roi=(x, y, 200, h))
    with pytest.raises(VisionError, match="partly outside"):
        marker_color_model(frame, (-3, y, w + 3, h))
    with pytest.raises(VisionError, match="does not overlap"):
        MarkerTracker.from_reference(frame, roi=(500, 500, 4, 4))


@pytest.mark.parametrize("roi", [(70, 50, 0, 10), (70, 50, 10, 0), (70, 50, -4, 4)])
def test_degenerate_region_is_refused(roi: tuple[int, int, int, int]) -> None:
    frame = _scene()
    with pytest.raises(VisionError, match="width and height >= 1"):
        MarkerTracker.from_reference(frame, roi=roi)


def test_tip_tracker_refuses_a_tissue_region() -> None:
    bg = tissue_background((_N, _N), np.random.default_rng(1))
    frame = draw_instrument(bg, (60.0, 70.0), -2.2, jaw_length_px=12, width_px=4, marker=False)[0]
    assert InstrumentTipTracker.from_reference(frame).update(frame).found
    with pytest.raises(VisionError, match="no pixel of the region"):  # red tissue: not grey
        InstrumentTipTracker.from_reference(frame, roi=(0, 0, 12, 12))
    # pale, washed-out tissue passes the grey mask: the contrast test refuses it
    pale = degrade(np.full((_N, _N, 3), (200, 170, 165), np.uint8), np.random.default_rng(2))
    with pytest.raises(VisionError, match="holds no distinct instrument tip"):
        InstrumentTipTracker.from_reference(pale, roi=(0, 0, 12, 12))


def test_automatic_region_that_fails_the_check_warns() -> None:
    frame = _scene()

    def whole_frame(f: np.ndarray) -> tuple[int, int, int, int]:
        return (0, 0, f.shape[1], f.shape[0])

    with pytest.warns(LapctlWarning, match="may be wrong.*back-projects onto"):
        window, _ = reference_model(frame, None, whole_frame, marker_color_model, None, "marker")
    assert window == (0, 0, _N, _N)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the detector's own region passes silently
        reference_model(frame, None, find_marker, marker_color_model, None, "marker")


def test_estimate_larger_than_the_frame_is_not_found() -> None:
    # a background model, built without from_reference's check: it matches the whole frame
    frame = _scene()
    model = marker_color_model(frame, (0, 0, 5, 5))
    tracker = CamShiftTracker(model, frame.shape, (0, 0, 5, 5))
    for _ in range(3):
        est = tracker.update(frame)
        assert not est.found
        assert tracker.lost
    tracker.reset()
    assert not tracker.update(frame).found  # the global search refuses it too


def test_grey_background_model_is_not_found() -> None:
    grey = np.full((_N, _N, 3), 150, np.uint8)
    model = instrument_color_model(grey, (10, 10, 10, 10))
    assert not CamShiftTracker(model, grey.shape, (10, 10, 10, 10)).update(grey).found
    assert not CamShiftTracker(model, grey.shape).update(grey).found


def _write_folder(path: Path, frames: list[np.ndarray]) -> None:
    path.mkdir()
    for i, f in enumerate(frames):
        cv2.imwrite(str(path / f"frame_{i:04d}.png"), cv2.cvtColor(f, cv2.COLOR_RGB2BGR))


@pytest.mark.parametrize(
    ("marker", "roi", "message"),
    [
        (False, "10,10,20,20", "holds no distinct marker"),
        (True, "0,0,5,5", "holds no distinct marker"),
        (True, "120,120,20,20", "partly outside the 128x128 image"),
        (True, "70,50,0,4", "width and height >= 1"),
    ],
)
def test_track_command_refuses_a_bad_region(
    tmp_path: Path, marker: bool, roi: str, message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    _write_folder(tmp_path / "v", [_scene(seed, marker) for seed in range(4)])
    out = tmp_path / "out"
    argv = ["track", str(tmp_path / "v"), "--out", str(out), "--roi", roi, "--no-progress"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "lapctl track: error:" in err and message in err
    assert not (out / "track.csv").exists()


def test_track_command_marker_region_still_tracks(tmp_path: Path) -> None:
    _write_folder(tmp_path / "v", [_scene(seed) for seed in range(4)])
    out = tmp_path / "out"
    x, y, w, h = find_marker(_scene(0))
    roi = f"{x - 4},{y - 4},{w + 8},{h + 8}"
    argv = ["track", str(tmp_path / "v"), "--out", str(out), "--roi", roi, "--no-progress"]
    assert main([*argv, "--no-video"]) == 0
    with open(out / "track.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["found"] for r in rows] == ["1"] * 4
    assert all(float(r["major_px"]) < 40.0 for r in rows)
