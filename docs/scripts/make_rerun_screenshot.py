"""Make docs/images/rerun_view.png: a Rerun recording of an episode, in the viewer, at its end.

Usage::

    .venv/bin/python docs/scripts/make_rerun_screenshot.py [--keep DIR]

Records one episode with ``lapctl render ... --rerun episode.rrd`` (ibvs-gated,
LapTrack, scenario A, seed 3, 256 px), opens the file in a headless Rerun
viewer (``rerun.Viewer.spawn(headless=True)``, 1280×720, the layout is the
blueprint stored in the recording), moves the time cursor to the last step a policy acted on (the frame after it
has no estimate),
paused, and saves the screenshot (in 256 colours if it is over 400 kB). It stops, writing
nothing, when a view reports an error or the viewer logs one.

The viewer needs a Vulkan driver; Mesa's software one, lavapipe (Debian's
``mesa-vulkan-drivers``), works. Writing ``.rrd`` files needs none.
"""

from __future__ import annotations

import argparse
import io
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import rerun as rr
from PIL import Image

ROOT = Path(__file__).resolve().parents[2]
OUT = ROOT / "docs" / "images" / "rerun_view.png"
WINDOW = "1280x720"
MAX_BYTES = 400_000
LOAD_TIMEOUT_S = 60.0
SETTLE_TRIES = 30


def record(rrd: Path) -> None:
    """The episode: ``lapctl render`` with ``--rerun`` (and its GIF, beside the file)."""
    cmd = [sys.executable, "-m", "lapctl.cli", "render", "--controller", "ibvs-gated",
           "--task", "track", "--scenario", "A", "--seed", "3", "--image-size", "256",
           "--out", str(rrd.with_suffix(".gif")), "--rerun", str(rrd)]  # fmt: skip
    subprocess.run(cmd, check=True, cwd=ROOT, timeout=600)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def viewer_executable() -> str:
    """The ``rerun`` of this environment (its ``bin`` may not be on ``PATH``)."""
    exe = shutil.which("rerun") or shutil.which("rerun", path=str(Path(sys.executable).parent))
    if exe is None:
        sys.exit("no `rerun` executable: pip install 'lapctl[viewer]'")
    return exe


def screenshot(rrd: Path) -> bytes:
    """Open ``rrd`` headless, put the cursor at its last acted step, take the screenshot (PNG)."""
    viewer = rr.Viewer.spawn(
        headless=True,
        port=free_port(),
        hide_welcome_screen=True,
        executable_path=viewer_executable(),
        extra_args=["--renderer", "vulkan", "--window-size", WINDOW],
    )
    try:
        viewer.open(str(rrd))
        deadline = time.monotonic() + LOAD_TIMEOUT_S
        while viewer.get_state().loading:
            if time.monotonic() > deadline:
                sys.exit(f"the viewer did not load {rrd} in {LOAD_TIMEOUT_S:.0f} s")
            time.sleep(0.2)
        (recording,) = viewer.get_state().recordings
        (step,) = [t for t in recording.timelines if t.name == "step"]
        if step.end is None:
            sys.exit(f"{rrd} has no steps")
        at = step.end - 1  # the last frame with an estimate and a decision
        viewer.set_time("step", sequence=at, play_state="paused")
        # the views settle (the plots fit their axes over a few frames): the first screenshot
        # that equals the one before
        png, previous = viewer.take_screenshot(), b""
        for _ in range(SETTLE_TRIES):
            if png == previous:
                break
            time.sleep(0.5)
            png, previous = viewer.take_screenshot(), png
        else:
            sys.exit(f"the view did not settle in {SETTLE_TRIES} screenshots")
        problems = [f"view {v.name!r}: {r.severity}: {r.summary}"
                    for v in viewer.get_state().views for r in v.reports]  # fmt: skip
        problems += [f"viewer: {e.target}: {e.message}"
                     for e in viewer.get_logs() if e.level == "ERROR"]  # fmt: skip
        if problems:
            sys.exit("the viewer reported errors, no screenshot written:\n" + "\n".join(problems))
        print(f"step {at}: {len(viewer.get_state().views)} views, no errors")
        return png
    finally:
        viewer.quit()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--keep", type=Path, default=None, help="write episode.rrd here")
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.keep if args.keep is not None else Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        rrd = folder / "episode.rrd"
        record(rrd)
        png = screenshot(rrd)
    image = Image.open(io.BytesIO(png)).convert("RGB")
    buf = io.BytesIO()
    image.save(buf, "PNG", optimize=True)
    if buf.tell() > MAX_BYTES:  # 256 colours then
        buf = io.BytesIO()
        image.quantize(colors=256, method=Image.Quantize.MEDIANCUT).save(buf, "PNG", optimize=True)
    if buf.tell() > MAX_BYTES:
        sys.exit(f"the screenshot is {buf.tell()} bytes, over {MAX_BYTES}")
    args.out.write_bytes(buf.getvalue())
    print(f"wrote {args.out} ({image.width}×{image.height}, {buf.tell() // 1000} kB)")


if __name__ == "__main__":
    main()
