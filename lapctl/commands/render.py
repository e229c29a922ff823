"""``lapctl render``: play one episode of a controller and save it as a GIF or MP4.

Each frame is the laparoscope view, upscaled, with the tolerance box (green),
the true marker position (cyan cross) and a caption. ``--record BAG`` also
writes the episode as a ROS 2 bag and ``--rerun FILE.rrd`` as a Rerun recording
(:class:`lapctl.runtime.recording.EpisodeRecorder`: the very frames of the
video). Every file is written whole or not at all. An MP4's frames are written
as they come; a GIF is encoded from all its frames at the end, so a render whose
frames would take more than :data:`MAX_GIF_BYTES` is refused up front.
"""

from __future__ import annotations

import argparse
import contextlib
from pathlib import Path
from typing import TYPE_CHECKING, Any

from lapctl._files import atomic_path
from lapctl._validation import check_seed
from lapctl.commands._options import (
    check_image_size,
    check_in,
    check_named,
    check_positive,
    check_writable,
)
from lapctl.errors import ConfigurationError, SimulationError

if TYPE_CHECKING:  # pragma: no cover
    from lapctl.runtime.bag import ImageFormat

__all__ = ["add_parser", "run", "annotate", "MAX_GIF_FPS", "MAX_MP4_FPS", "MAX_GIF_BYTES"]

#: The highest ``--fps`` of a GIF, which stores each frame's delay in units of 10 ms.
MAX_GIF_FPS = 100.0
#: The highest ``--fps`` of an MP4 (OpenCV's writer refuses far higher rates only at the end).
MAX_MP4_FPS = 1000.0
#: The most memory a GIF's frames may take (they are encoded together at the end; an MP4's
#: frames are written as they come).
MAX_GIF_BYTES = 2 * 2**30


def add_parser(sub: Any) -> None:
    """Add the ``render`` sub-command."""
    from lapctl.evaluation.controllers import CONTROLLERS
    from lapctl.task import SCENARIOS, TASKS, TRAJECTORIES

    p = sub.add_parser(
        "render",
        help="save one episode of a controller as a GIF or MP4",
        description=__doc__.splitlines()[0],
    )
    arg = p.add_argument
    arg("--controller", default="ibvs", help=f"one of: {', '.join(CONTROLLERS)} (default ibvs)")
    arg("--task", default="recover", choices=list(TASKS))
    arg("--scenario", default="A", choices=list(SCENARIOS))
    arg("--trajectory", default="curve", choices=list(TRAJECTORIES))
    arg("--seed", type=int, default=0)
    arg("--image-size", type=int, default=128, help="observation size (px)")
    arg(
        "--scale",
        type=int,
        default=3,
        help="upscaling of the saved frames (default 3; --image-size x --scale at most 4096)",
    )
    arg(
        "--fps",
        type=float,
        default=10.0,
        help=f"frames per second (default 10; at most {MAX_GIF_FPS:g} for a GIF, "
        f"{MAX_MP4_FPS:g} for an MP4)",
    )
    arg("--dqn-model")
    arg("--out", default="episode.gif", help="output .gif or .mp4 (default episode.gif)")
    arg("--record", metavar="BAG", help="also write a ROS 2 bag BAG (pip install 'lapctl[ros]')")
    arg(
        "--record-format",
        choices=["raw", "png"],
        help="--record: frames as sensor_msgs/Image rgb8 (raw, default) or lossless PNG",
    )
    arg("--rerun", metavar="FILE.rrd", help="also write a Rerun recording (lapctl[viewer])")
    p.set_defaults(func=run)


def annotate(frame: Any, info: dict[str, Any], step: int, reward: float, scale: int) -> Any:
    """The frame, upscaled, with the tolerance box, the true marker position and a caption."""
    import cv2
    import numpy as np

    h, w = frame.shape[:2]
    img = cv2.resize(frame, (w * scale, h * scale), interpolation=cv2.INTER_NEAREST)
    tol = np.asarray(info["tolerance"], dtype=float)
    tgt = np.asarray(info["target_features"], dtype=float)
    W, H = w * scale, h * scale

    def px(x: float, y: float) -> tuple[int, int]:
        return int(round((x * w / 2 + (w - 1) / 2 + 0.5) * scale)), int(
            round((y * h / 2 + (h - 1) / 2 + 0.5) * scale)
        )

    cv2.rectangle(
        img,
        px(tgt[0] - tol[0] / 2, tgt[1] - tol[1] / 2),
        px(tgt[0] + tol[0] / 2, tgt[1] + tol[1] / 2),
        (60, 230, 60),
        1,
    )
    f = np.asarray(info["features"], dtype=float)
    if np.all(np.isfinite(f)):
        cv2.drawMarker(img, px(f[0], f[1]), (0, 230, 255), cv2.MARKER_CROSS, 10, 1)
    status = "in tolerance" if info["in_tolerance"] else ("OUT" if info["out_of_bounds"] else "")
    text = f"step {step:3d}  r {reward:+.2f}  x {f[0]:+.2f} y {f[1]:+.2f} s {f[2]:.3f} {status}"
    cv2.rectangle(img, (0, H - 16), (W, H), (0, 0, 0), -1)
    cv2.putText(
        img, text, (3, H - 4), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (255, 255, 255), 1, cv2.LINE_AA
    )
    return img


def run(args: argparse.Namespace) -> int:
    """Render the episode; returns the exit status."""
    import lapctl  # noqa: F401
    from lapctl.camera import MAX_IMAGE_SIDE
    from lapctl.evaluation.controllers import build_controller
    from lapctl.evaluation.episode import policy_seed
    from lapctl.task import make_env

    check_seed(args.seed, "--seed", allow_none=False)  # the one seed rule of every command
    out = Path(check_named(args.out, "--out", "a .gif or .mp4 file"))
    suffix = out.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise ConfigurationError(f"--out must end in .gif or .mp4, got {out.name!r}")
    check_image_size(args.image_size)
    check_in(
        args.scale,
        "--scale",
        1,
        max(1, MAX_IMAGE_SIDE // args.image_size),
        f"the saved frames' side, --image-size x --scale, is at most {MAX_IMAGE_SIDE} px",
    )
    top = MAX_GIF_FPS if suffix == ".gif" else MAX_MP4_FPS
    if check_positive(args.fps, "--fps") > top:
        what = "a GIF (it keeps frame delays in 10 ms)" if suffix == ".gif" else "an MP4"
        raise ConfigurationError(f"--fps must be at most {top:g} for {what}, got {args.fps:g}")
    check_writable(out.parent, "--out")  # its missing folders are made when it is written
    bag, rrd = _check_recording(args)
    # build_controller refuses an unknown controller, or one that does not run the task
    policy, mode = build_controller(
        args.controller, args.task, args.scenario, dqn_model=args.dqn_model
    )
    trajectory = args.trajectory if args.task == "track" else None  # recovery has none
    env = make_env(args.task, args.scenario, mode, args.image_size, trajectory)
    side = args.image_size * args.scale
    if suffix == ".gif":  # a GIF is encoded from all its frames at once: they are kept
        lap: Any = env.unwrapped  # a LapRecoverEnv or LapTrackEnv
        count = int(lap.max_steps) + 1
        need = count * side * side * 3
        if need > MAX_GIF_BYTES:
            env.close()
            raise ConfigurationError(
                f"a GIF keeps every frame in memory until it is written: {need / 2**20:.0f} "
                f"MiB for {count} frames of {side} px, more than "
                f"{MAX_GIF_BYTES / 2**20:.0f} MiB; write an .mp4 (its frames are streamed), or "
                "lower --scale or --image-size"
            )
    out.parent.mkdir(parents=True, exist_ok=True)  # as bench, eval and export make theirs
    with contextlib.ExitStack() as sinks:  # the video, the bag and the .rrd: whole, or dropped
        try:  # the env is closed whatever fails, the video's writer included
            tmp = sinks.enter_context(atomic_path(out, suffix))
            write = _writer(tmp, suffix, side, args.fps, sinks)
            env = _recording(env, policy, bag, rrd, args.record_format or "raw", sinks)
            obs, info = env.reset(seed=args.seed)
            policy.reset(seed=policy_seed(args.seed))
            write(annotate(obs, info, 0, 0.0, args.scale))
            step = 0
            while True:
                obs, reward, term, trunc, info = env.step(policy.act(obs, info))
                step += 1
                write(annotate(obs, info, step, float(reward), args.scale))
                if term or trunc:
                    break
        finally:
            env.close()
    ok = info.get("success")
    wrote = ", ".join(str(p) for p in (out, bag, rrd) if p is not None)
    print(
        f"{args.controller} {args.task} {args.scenario}: {step} steps, success={ok}; wrote {wrote}"
    )
    return 0


def _writer(tmp: Path, suffix: str, side: int, fps: float, sinks: Any) -> Any:
    """A function that takes each RGB frame of the video ``tmp``; its end is entered in ``sinks``.

    An MP4's frames go to OpenCV's writer as they come. A GIF's are kept and encoded
    when ``sinks`` closes without an error (Pillow builds its palettes from all of them).
    """
    import cv2
    import imageio.v3 as iio

    if suffix == ".mp4":
        writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter.fourcc(*"mp4v"), fps, (side, side))
        if not writer.isOpened():
            raise SimulationError("OpenCV could not open an MP4 writer")
        sinks.callback(writer.release)  # before atomic_path moves the file into place
        return lambda frame: writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    frames: list[Any] = []

    @contextlib.contextmanager
    def encode() -> Any:
        yield
        iio.imwrite(tmp, frames, duration=1000.0 / fps, loop=0)  # only after a whole episode

    sinks.enter_context(encode())
    return frames.append


def _check_recording(args: argparse.Namespace) -> tuple[Path | None, Path | None]:
    """``--record`` and ``--rerun``, checked (and their extras found) before the episode plays."""
    from lapctl.commands._record import (
        check_bag_target,
        check_rrd_target,
        require_rerun,
        require_ros,
    )

    if args.record is None and args.record_format is not None:
        raise ConfigurationError(
            "--record-format belongs to --record BAG: add --record, or drop it"
        )
    bag = None if args.record is None else check_bag_target(args.record, "--record")
    rrd = None if args.rerun is None else check_rrd_target(args.rerun, "--rerun")
    if bag is not None and rrd is not None and bag.absolute() == rrd.absolute():
        raise ConfigurationError("--record and --rerun name the same path")
    if bag is not None:
        require_ros()
    if rrd is not None:
        require_rerun()
    return bag, rrd


def _recording(
    env: Any,
    policy: Any,
    bag: Path | None,
    rrd: Path | None,
    image_format: ImageFormat,
    sinks: Any,
) -> Any:
    """``env``, wrapped to hand every step to the writers given (entered in ``sinks``)."""
    if bag is None and rrd is None:
        return env
    from lapctl.commands._record import open_writers
    from lapctl.runtime.recording import EpisodeRecorder

    unwrapped = env.unwrapped
    camera, arm = getattr(unwrapped, "camera", None), getattr(unwrapped, "arm", None)
    writers = open_writers(sinks, bag, rrd, camera=camera, arm=arm, image_format=image_format)
    return EpisodeRecorder(env, writers, policy=policy)
