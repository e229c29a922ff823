"""``lapctl track VIDEO``: run the marker (or marker-less tip) tracker over a video or a bag.

VIDEO is a video file, a folder of frames (sorted by name), or a ROS 2 bag
(``--topic``: its image topic). The colour model is learnt from the first frame
(``--roi``, or found automatically). Writes ``OUT/track.csv`` (:data:`CSV_COLUMNS`)
and ``OUT/annotated.mp4``; for a bag (or ``--bag``) ``OUT/track_bag``, the frames
and estimates at the input's stamps; ``--rerun FILE.rrd`` a Rerun view. Every file
is written whole or not at all, and OUT is locked for the run.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from tqdm import tqdm

from lapctl._files import atomic_path, locked_folder
from lapctl.camera import CameraIntrinsics
from lapctl.commands._options import check_named
from lapctl.errors import ConfigurationError, VisionError
from lapctl.vision import (
    InstrumentEstimate,
    InstrumentGeometry,
    InstrumentTipTracker,
    MarkerTracker,
)
from lapctl.vision.tracker import CamShiftTracker

__all__ = ["add_parser", "run", "read_frames", "CSV_COLUMNS"]

#: Columns of ``track.csv``.
CSV_COLUMNS = tuple("frame found u_px v_px major_px minor_px angle_rad confidence x y size".split())
_IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"}


def add_parser(subparsers: Any) -> None:
    """Add the ``track`` sub-command to ``subparsers``."""
    p = subparsers.add_parser(
        "track",
        help="track the marker (or the instrument tip) through a video or a folder of frames",
        description=__doc__.splitlines()[0] if __doc__ else None,
    )
    arg = p.add_argument
    arg("video", metavar="VIDEO", help="video file, folder of frames, or ROS 2 bag")
    arg("--topic", help="a bag's image topic (default: its first image topic)")
    arg(
        "--bag",
        action=argparse.BooleanOptionalAction,
        help="write OUT/track_bag, the frames and estimates as a ROS 2 bag (default: for a bag)",
    )
    arg(
        "--rerun", metavar="FILE.rrd", help="also write a Rerun view (pip install 'lapctl[viewer]')"
    )
    arg("--out", default="track-out", help="output folder (default: track-out)")
    arg("--roi", help="marker window in the first frame, X,Y,W,H in pixels (default: found)")
    arg("--markerless", action="store_true", help="track the instrument's grey tip (scenario C)")
    arg("--tip-region", action="store_true", help="--markerless: the tip region's own features")
    arg("--fps", type=float, help="frame rate of the annotated video")
    p.add_argument("--no-video", action="store_true", help="write only the CSV")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.set_defaults(func=run)


def _parse_roi(text: str | None) -> tuple[int, int, int, int] | None:
    if text is None:
        return None
    try:
        x, y, w, h = (int(v) for v in text.split(","))
    except ValueError as exc:
        raise ConfigurationError(f"--roi must be X,Y,W,H (four integers), got {text!r}") from exc
    return (x, y, w, h)


def read_frames(path: Path) -> tuple[Iterator[np.ndarray], int | None, float | None]:
    """Open a video file or a folder of frames: uint8 RGB frames, their count and rate if known.

    Raises:
        ConfigurationError: A ``path`` that does not exist.
        VisionError: One that holds no readable frame.
    """
    if not path.exists():
        raise ConfigurationError(f"VIDEO {str(path)!r} does not exist")
    if path.is_dir():
        files = sorted(f for f in path.iterdir() if f.suffix.lower() in _IMAGE_SUFFIXES)
        if not files:
            raise VisionError(
                f"folder {str(path)!r} holds no frames ({', '.join(sorted(_IMAGE_SUFFIXES))})"
            )

        def images() -> Iterator[np.ndarray]:
            for f in files:
                bgr = cv2.imread(str(f), cv2.IMREAD_COLOR)
                if bgr is None:
                    raise VisionError(f"cannot read the image {str(f)!r}")
                yield cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

        return images(), len(files), None
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise VisionError(f"cannot open {str(path)!r} as a video")
    count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    fps = float(cap.get(cv2.CAP_PROP_FPS))

    def video() -> Iterator[np.ndarray]:
        try:
            while True:
                ok, bgr = cap.read()
                if not ok:
                    return
                yield cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        finally:
            cap.release()

    return video(), (count if count > 0 else None), (fps if fps > 0 else None)


def _bag_frames(
    path: Path, topic: str | None, stack: contextlib.ExitStack
) -> tuple[Iterator[tuple[int | None, np.ndarray]], CameraIntrinsics | None]:
    """The ``(stamp_ns, frame)`` of a bag's image topic (open until ``stack`` closes), its camera."""
    from lapctl.runtime.bag import BagReader

    reader = stack.enter_context(BagReader(path))
    images = reader.images(topic)  # the topic is checked here, before OUT is made
    return ((im.stamp_ns, im.image) for im in images), reader.camera_intrinsics()


def _annotate(frame: np.ndarray, est: InstrumentEstimate) -> np.ndarray:
    bgr = cv2.cvtColor(frame, cv2.COLOR_RGB2BGR)
    scale = max(1, round(max(frame.shape[:2]) / 256))
    if est.found:
        if est.window is not None:
            x, y, w, h = est.window
            cv2.rectangle(bgr, (x, y), (x + w - 1, y + h - 1), (255, 200, 0), scale)
        center = (float(est.center[0]), float(est.center[1]))
        axes = (max(est.major, 1.0), max(est.minor, 1.0))
        box = (center, axes, math.degrees(est.angle))
        cv2.ellipse(bgr, box, (0, 255, 255), scale, cv2.LINE_AA)
        mark = (round(center[0]), round(center[1]))
        cv2.drawMarker(bgr, mark, (0, 255, 255), cv2.MARKER_CROSS, 4 * scale, scale)
    else:
        font = cv2.FONT_HERSHEY_SIMPLEX
        cv2.putText(bgr, "lost", (4, 14 * scale), font, 0.4 * scale, (255, 255, 255), scale)
    return bgr


def _row(index: int, est: InstrumentEstimate) -> list[Any]:
    four = (est.center[0], est.center[1], est.major, est.minor)
    return [
        index,
        int(est.found),
        *(f"{v:.4f}" for v in four),
        f"{est.angle:.6f}",
        f"{est.confidence:.4f}",
        *(f"{v:.6f}" for v in est.features[:3]),
    ]


def run(args: argparse.Namespace) -> int:
    """Run the sub-command; returns the exit status (lapctl errors exit 2 in :mod:`lapctl.cli`)."""
    roi = _parse_roi(args.roi)
    if args.fps is not None and not (math.isfinite(args.fps) and args.fps > 0):
        raise ConfigurationError(f"--fps must be > 0, got {args.fps}")
    if args.tip_region and not args.markerless:
        raise ConfigurationError("--tip-region needs --markerless")
    check_named(args.out, "--out")
    from lapctl.commands._record import check_rrd_target, require_rerun, require_ros
    from lapctl.evaluation.report import check_out_dir
    from lapctl.runtime.bag import is_bag

    path = Path(args.video)
    from_bag = is_bag(path)
    if args.topic is not None and not from_bag:
        raise ConfigurationError(f"--topic reads a ROS 2 bag; {args.video!r} is not one")
    write_bag = from_bag if args.bag is None else args.bag
    if write_bag:
        require_ros()
    rrd = None if args.rerun is None else check_rrd_target(args.rerun, "--rerun")
    if rrd is not None:
        require_rerun()
    with contextlib.ExitStack() as stack:
        camera = None
        if from_bag:
            stamped, camera = _bag_frames(path, args.topic, stack)
            total, fps = None, None
        else:
            frames, total, fps = read_frames(path)
            stamped = ((None, f) for f in frames)
        out = check_out_dir(args.out)
        stack.enter_context(locked_folder(out))  # the whole run: a second one into OUT is refused
        return _track(args, stamped, total, fps, roi, out, camera, write_bag, rrd)


#: The bag ``lapctl track`` writes in OUT.
_BAG_NAME = "track_bag"


def _track(
    args: argparse.Namespace,
    frames: Iterator[tuple[int | None, np.ndarray]],
    total: int | None,
    fps: float | None,
    roi: tuple[int, int, int, int] | None,
    out: Path,
    camera: CameraIntrinsics | None = None,
    write_bag: bool = False,
    rrd: Path | None = None,
) -> int:
    from lapctl.commands._record import open_writers
    from lapctl.runtime.recording import ControlClock, StepRecord

    csv_path, video_path = out / "track.csv", out / "annotated.mp4"
    writer: cv2.VideoWriter | None = None
    tracker: CamShiftTracker | None = None
    rate = args.fps or fps or 10.0  # of the annotated video, and the stamps of a video's frames
    clock = ControlClock(1.0 / rate)
    n = found = 0
    try:
        # each file appears whole or not at all: the video first, then the table
        with contextlib.ExitStack() as files:
            bag = out / _BAG_NAME if write_bag else None
            sinks = open_writers(files, bag, rrd, camera=camera, image_format="png")
            tmp_csv = files.enter_context(atomic_path(csv_path, ".csv"))
            tmp_video = (
                None if args.no_video else files.enter_context(atomic_path(video_path, ".mp4"))
            )
            with open(tmp_csv, "w", newline="") as fh:
                table = csv.writer(fh)
                table.writerow(CSV_COLUMNS)
                for index, (stamp, frame) in enumerate(
                    tqdm(frames, total=total, unit="frame", disable=args.no_progress, desc="track")
                ):
                    if tracker is None:
                        if args.markerless:
                            geometry = None if args.tip_region else InstrumentGeometry()
                            tracker = InstrumentTipTracker.from_reference(
                                frame, roi, geometry=geometry
                            )
                        else:
                            tracker = MarkerTracker.from_reference(frame, roi)
                    est = tracker.update(frame)
                    table.writerow(_row(index, est))
                    if sinks:
                        t = clock.stamp_ns(index) if stamp is None else stamp
                        record = StepRecord(index, t, image=frame, estimate=est)
                        for sink in sinks:
                            sink.write_step(record)
                    n += 1
                    found += int(est.found)
                    if tmp_video is not None:
                        if writer is None:
                            h, w = frame.shape[:2]
                            fourcc = cv2.VideoWriter.fourcc(*"mp4v")
                            writer = cv2.VideoWriter(str(tmp_video), fourcc, rate, (w, h))
                            if not writer.isOpened():
                                raise VisionError(f"cannot write an mp4 video to {str(out)!r}")
                        writer.write(_annotate(frame, est))
            if n == 0:
                raise VisionError(f"{args.video!r} holds no readable frame")
            if writer is not None:
                writer.release()
                writer = None
    except cv2.error as exc:
        raise VisionError(f"OpenCV failed: {exc.msg.strip()}") from exc
    finally:
        if writer is not None:
            writer.release()
    outputs = ", ".join(
        str(p)
        for p in (
            csv_path,
            None if args.no_video else video_path,
            out / _BAG_NAME if write_bag else None,
            rrd,
        )
        if p is not None
    )
    print(f"tracked {n} frames, found in {found} ({100.0 * found / n:.1f} %); wrote {outputs}")
    return 0
