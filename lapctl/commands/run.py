"""``lapctl run``: the control loop, from a camera source through a controller to an arm.

``--source sim`` runs the simulator (the loop's driver moves the simulated
arm); ``--source VIDEO`` (a video file, or a camera's device index such as
``0``) and ``--source BAG`` (a rosbag2 folder or an ``.mcap`` file) run a dry
run: a virtual arm takes the commands, nothing moves. ``--record DIR`` writes
the joint readings and commands as a rosbag2 folder ``DIR``. The run ends
after ``--frames N`` cycles, ``--duration S`` seconds, at the end of the
footage, or at a stop of the watchdog, and prints the capture-to-command
latency (median, 99th percentile), the deadline misses and every hold and
stop with its reason. Exit status: 0 after a normal end, 1 when the watchdog
stopped the arm, 2 for bad input, 130 when interrupted.
"""

from __future__ import annotations

import argparse
import contextlib
import math
from pathlib import Path
from typing import Any

from lapctl._validation import check_int, check_seed, choice
from lapctl.commands._options import check_image_size, check_in
from lapctl.commands._options import check_positive as _positive
from lapctl.errors import ConfigurationError

__all__ = ["add_parser", "run", "MAX_RATE_HZ", "SIM_MIN_RATE_HZ"]

#: The fastest rate ``--rate`` takes (Hz).
MAX_RATE_HZ = 1000.0
#: The slowest rate the simulator runs at: its steps are at most 2°, 2°, 10 mm, the
#: controllers' steps per 0.1 s (at 10 Hz one loop cycle is one env step).
SIM_MIN_RATE_HZ = 10.0
#: The most cycles ``--frames`` takes.
MAX_FRAMES = 10_000_000


def add_parser(sub: Any) -> None:
    """Add the ``run`` sub-command."""
    from lapctl.evaluation.controllers import CONTROLLERS
    from lapctl.task import SCENARIOS, TASKS, TRAJECTORIES

    p = sub.add_parser(
        "run",
        help="run the control loop: a camera source, a controller, an arm, and the watchdog",
        description=__doc__.splitlines()[0] if __doc__ else None,
    )
    p.add_argument(
        "--source",
        required=True,
        metavar="sim|VIDEO|BAG|DEVICE",
        help="'sim', a video file, a rosbag2 folder or .mcap file, or a camera device index",
    )
    p.add_argument(
        "--controller", default="ibvs", help=f"one of: {', '.join(CONTROLLERS)} (default ibvs)"
    )
    p.add_argument("--record", default=None, metavar="DIR", help="write a rosbag2 folder DIR")
    p.add_argument("--rate", type=float, default=30.0, help="cycles per second (default 30)")
    until = p.add_mutually_exclusive_group()
    until.add_argument("--duration", type=float, default=None, metavar="S", help="run S seconds")
    until.add_argument("--frames", type=int, default=None, metavar="N", help="run N cycles")
    p.add_argument("--task", default="track", choices=list(TASKS), help="sim: the task (track)")
    p.add_argument("--scenario", default="A", choices=list(SCENARIOS), help="sim: scene (A)")
    p.add_argument(
        "--trajectory", default="random", choices=list(TRAJECTORIES), help="sim, track: (random)"
    )
    p.add_argument("--seed", type=int, default=0, help="sim episode and controller seed (0)")
    p.add_argument(
        "--image-size",
        type=int,
        default=None,
        help="sim: the rendered size (default 128, or the DQN's); VIDEO/BAG: resize frames "
        "to N x N (default: as they are, or the DQN's size)",
    )
    p.add_argument("--topic", default=None, help="BAG: the image topic (default: the first)")
    p.add_argument("--dqn-model", default=None, help="the DQN checkpoint (default: shipped)")
    w = p.add_argument_group("watchdog bounds")
    w.add_argument("--stale-ms", type=float, default=100.0, help="oldest frame acted on (100)")
    w.add_argument(
        "--frozen-ms", type=float, default=500.0, help="longest unchanged image, 0: off (500)"
    )
    w.add_argument("--lost-ms", type=float, default=250.0, help="longest lost instrument (250)")
    w.add_argument("--miss-limit", type=int, default=3, help="missed deadlines in a row (3)")
    w.add_argument("--rcm-mm", type=float, default=2.0, help="largest RCM error of a target (2)")
    w.add_argument(
        "--command-timeout-ms", type=float, default=100.0, help="slowest driver command (100)"
    )
    p.set_defaults(func=run)


def _source_kind(spec: str) -> str:
    if spec == "sim":
        return "sim"
    if spec.isdigit():
        return "device"
    path = Path(spec)
    if not path.exists():
        raise ConfigurationError(
            f"--source {spec!r}: no such file or folder (give sim, a video file, a bag, or a "
            "device index)"
        )
    if path.is_dir() or path.suffix.lower() == ".mcap":
        return "bag"  # the bag reader says what is wrong with a folder that is not one
    return "video"


def _watchdog(args: argparse.Namespace) -> Any:
    from lapctl.runtime.watchdog import Watchdog

    frozen = _positive(args.frozen_ms, "--frozen-ms") if args.frozen_ms != 0 else None
    check_int(args.miss_limit, "--miss-limit", 1)
    return Watchdog(
        stale_s=_positive(args.stale_ms, "--stale-ms") / 1e3,
        frozen_s=None if frozen is None else frozen / 1e3,
        lost_s=_positive(args.lost_ms, "--lost-ms") / 1e3,
        miss_limit=args.miss_limit,
        rcm_error_m=_positive(args.rcm_mm, "--rcm-mm") / 1e3,
        command_timeout_s=_positive(args.command_timeout_ms, "--command-timeout-ms") / 1e3,
    )


def _check_record(record: str | None) -> Path | None:
    if record is None:
        return None
    from lapctl.commands._record import check_bag_target, require_ros

    path = check_bag_target(record)  # as render --record: a bag there is replaced
    require_ros()
    return path


def run(args: argparse.Namespace) -> int:
    """Run the loop; returns the exit status."""
    from lapctl.evaluation.controllers import CONTROLLERS, dqn_image_size

    # every flag is checked before a file, a camera or a simulator is opened
    check_seed(args.seed, "--seed", allow_none=False)
    rate = _positive(args.rate, "--rate")
    if rate > MAX_RATE_HZ:
        raise ConfigurationError(f"--rate must be <= {MAX_RATE_HZ:g} Hz, got {args.rate:g}")
    duration = None if args.duration is None else _positive(args.duration, "--duration")
    if args.frames is not None:
        check_in(args.frames, "--frames", 1, MAX_FRAMES)
    choice(args.controller, CONTROLLERS, "controller")
    kind = _source_kind(args.source)
    if kind == "sim" and rate < SIM_MIN_RATE_HZ:
        raise ConfigurationError(
            f"--rate must be >= {SIM_MIN_RATE_HZ:g} Hz with --source sim (the simulator steps "
            f"at most 2°, 2°, 10 mm, the controllers' steps per 0.1 s); got {args.rate:g}"
        )
    if args.controller == "ibvs-oracle" and kind != "sim":
        raise ConfigurationError("ibvs-oracle reads the simulator's ground truth: use --source sim")
    if args.topic is not None and kind != "bag":
        raise ConfigurationError("--topic is for a bag source")
    if args.image_size is not None:
        check_image_size(args.image_size)
    watchdog = _watchdog(args)
    record = _check_record(args.record)
    size = args.image_size
    if args.controller == "dqn":
        model_size = dqn_image_size(args.dqn_model)
        if size is not None and size != model_size:
            raise ConfigurationError(
                f"the DQN takes {model_size} x {model_size} frames; --image-size {size} differs"
            )
        size = model_size

    from lapctl.runtime import ControlLoop, DryRunDriver, SimDriver, SimSource, make_controller
    from lapctl.runtime.drivers import RecordingDriver
    from lapctl.runtime.sources import BagSource, OpenCVSource

    controller = make_controller(args.controller, scenario=args.scenario, dqn_model=args.dqn_model)
    with contextlib.ExitStack() as stack:
        if kind == "sim":
            steps = args.frames
            if duration is not None:
                steps = math.ceil(duration * rate) + 1
            extra: dict[str, Any] = (
                {"terminate_on_success": False} if args.task == "recover" else {}
            )
            source: Any = SimSource.from_task(
                args.task,
                args.scenario,
                image_size=size or 128,
                trajectory=args.trajectory if args.task == "track" else None,
                max_steps=steps,
                seed=args.seed,
                **extra,
            )
            stack.callback(source.close)
            driver: Any = SimDriver(source)
            what = f"sim ({args.task}, scenario {args.scenario})"
        else:
            resize = None if size is None else (size, size)
            if kind == "bag":
                source = BagSource(args.source, topic=args.topic, size=resize)
            else:
                source = OpenCVSource(args.source, size=resize)
            stack.callback(source.close)
            driver = DryRunDriver(arm=watchdog.arm)
            what = f"{kind} {args.source} (dry run)"
        if record is not None:
            driver = stack.enter_context(
                RecordingDriver(driver, record, arm=watchdog.arm, overwrite=True)
            )
        loop = ControlLoop(source, controller, driver, watchdog=watchdog, rate_hz=rate)
        print(f"lapctl run: {what} -> {args.controller} at {rate:g} Hz")
        result = loop.run(max_cycles=args.frames, duration_s=duration, seed=args.seed)
    _report(result, record)
    if result.end == "interrupted":
        return 130
    return 1 if result.stopped else 0


def _report(result: Any, record: Path | None) -> None:
    import numpy as np

    lat = result.latency()
    print(
        f"{result.cycles} cycles: {result.frames} frames, {result.commands} commands, "
        f"{result.holds} holds, {result.deadline_misses} deadline misses"
    )
    if lat.commands:
        print(
            f"capture-to-command latency: median {lat.median_ms:.2f} ms, "
            f"p99 {lat.p99_ms:.2f} ms, max {lat.max_ms:.2f} ms ({lat.commands} commands)"
        )
    else:
        print("capture-to-command latency: no command was sent")
    if result.controller_s:
        ctl = 1e3 * float(np.median(result.controller_s))
        over = 1e3 * float(np.median(result.overhead_s))
        print(f"controller: median {ctl:.2f} ms per frame; loop overhead: median {over:.3f} ms")
    holds = result.holds_by_rule()
    print("holds: " + (", ".join(f"{k} x{v}" for k, v in holds.items()) if holds else "none"))
    print("events:")
    for event in result.events:
        print(f"  {event}")
    if record is not None and record.exists():
        print(f"wrote {record}")
