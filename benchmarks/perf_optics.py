"""Cost of the endoscope optics (lapctl.sim.optics) against a plain copy and a render.

On a real frame: the env's scenario-A render at its first recovery start
state, with the depth buffer of that same render (PyBullet's
``getCameraImage`` is wrapped while the scene renders, so no second render is
made). At 128 and 512 px, interleaved in one run:

``copy``
    ``frame.copy()``, the cost of handing the frame on unchanged;
``optics (defaults)``
    :class:`~lapctl.sim.optics.EndoscopeOptics` with its defaults (tip light,
    lens distortion, vignetting, sensor noise; no smoke, no blur);
``optics (all on)``
    the defaults with smoke (10 /m) and a 10 px motion (3 px of blur);
``render``
    the scene's render alone (``LaparoscopeScene.render``, what an observation
    costs in A).

The ratios ``(render + optics) / render`` are what the optics add to an
observation. Also timed: the tissue alone as the flat patch and as the cavity
floor (:mod:`lapctl.sim.cavity`, textured with a tissue look) meshed with 48
(the default) and 24 cells a side, each in a bare PyBullet client with the
home camera, so the cost of the relief mesh is seen apart from the optics.

Usage::

    .venv/bin/python benchmarks/perf_optics.py [--repeats 200] [--out benchmarks/results/perf_optics]

Writes ``perf_optics.json`` and ``perf_optics.md`` with the command, the
commit, the machine and the load average. Medians of interleaved repeats; the
machine's other work shows in the load average, and only ratios from one run
compare.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any
from unittest import mock

import gymnasium as gym
import numpy as np
from _common import RESULTS, command_line, git_commit, machine, main_guard

import lapctl  # noqa: F401  (registers the envs)
import lapctl.sim.scene as scene_module
from lapctl._files import atomic_write_text
from lapctl.camera import CameraIntrinsics
from lapctl.errors import ConfigurationError
from lapctl.evaluation.report import check_out_dir
from lapctl.sim.cavity import CavityShape, write_cavity_obj
from lapctl.sim.meshes import TISSUE_MESH
from lapctl.sim.optics import EndoscopeOptics
from lapctl.sim.tissue_looks import write_tissue_look

NAME = "perf_optics"
SIZES = (128, 512)


def _interleaved(fns: dict[str, Callable[[], Any]], repeats: int) -> dict[str, float]:
    """Median ms of each function, called in turn ``repeats`` times (after one warm call)."""
    times: dict[str, list[float]] = {k: [] for k in fns}
    for fn in fns.values():
        fn()
    for _ in range(repeats):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - t0)
    return {k: float(np.median(v) * 1e3) for k, v in times.items()}


def _frame_and_depth(size: int) -> tuple[Any, Any, np.ndarray, np.ndarray, CameraIntrinsics]:
    """The env's scene, camera pose, rendered frame and the same render's depth buffer."""
    env = gym.make("lapctl/LapRecover-v0", scenario="A", image_size=size)
    env.reset(seed=0)
    u = env.unwrapped
    T = u.arm.camera_pose(u._q)
    cam = u.render_camera
    captured: dict[str, Any] = {}
    real = scene_module.p.getCameraImage

    def capture(*args: Any, **kwargs: Any) -> Any:
        out = real(*args, **kwargs)
        captured["depth"] = out[3]
        return out

    with mock.patch.object(scene_module.p, "getCameraImage", capture):
        frame, _ = u._scene.render(T, cam, reuse=False)  # drawn now, not a kept frame
    depth = np.asarray(captured["depth"], dtype=np.float32).reshape(cam.height, cam.width)
    return env, (u, T), frame, depth, cam


def _tissue_renders(size: int, repeats: int) -> dict[str, float]:
    """Render ms of the flat tissue patch and of the textured cavity floor, alone."""
    import pybullet as p

    cam = CameraIntrinsics(size, size)
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        meshes = [("flat patch", TISSUE_MESH)]
        for cells in (48, 24):
            meshes.append(
                (
                    f"cavity floor ({cells} cells)",
                    write_cavity_obj(
                        Path(tmp) / f"cavity{cells}.obj", CavityShape(resolution=cells)
                    ),
                )
            )
        texture = write_tissue_look(Path(tmp) / "liver.png", "liver", seed=0)
        fns = {}
        clients = []
        for name, path in meshes:
            cid = p.connect(p.DIRECT)
            clients.append(cid)
            vis = p.createVisualShape(p.GEOM_MESH, fileName=str(path), physicsClientId=cid)
            body = p.createMultiBody(baseMass=0, baseVisualShapeIndex=vis, physicsClientId=cid)
            tex = p.loadTexture(str(texture), physicsClientId=cid)
            p.changeVisualShape(body, -1, textureUniqueId=tex, physicsClientId=cid)
            view = p.computeViewMatrix([0, 0, 0.1], [0, 0, 0], [0, 1, 0], physicsClientId=cid)
            proj = p.computeProjectionMatrixFOV(
                cam.fov_y_deg, 1.0, cam.near_m, cam.far_m, physicsClientId=cid
            )
            fns[name] = lambda cid=cid, view=view, proj=proj: p.getCameraImage(
                size, size, view, proj, renderer=p.ER_TINY_RENDERER, physicsClientId=cid
            )
        try:
            out = _interleaved(fns, repeats)
        finally:
            for cid in clients:
                p.disconnect(cid)
    return out


def _time_optics(
    size: int, repeats: int, defaults: EndoscopeOptics, all_on: EndoscopeOptics
) -> dict[str, float]:
    """Median ms of a copy, the two optics variants and the render, on one A frame."""
    env, (u, T), frame, depth, cam = _frame_and_depth(size)
    rng = np.random.default_rng(0)
    try:
        return _interleaved(
            {
                "copy": frame.copy,
                "optics (defaults)": lambda: defaults.apply(frame, depth, cam, rng=rng),
                "optics (all on)": lambda: all_on.apply(
                    frame, depth, cam, rng=rng, motion_px=(10.0, 0.0)
                ),
                "render": lambda: u._scene.render(T, cam, reuse=False),
            },
            repeats,
        )
    finally:
        env.close()


def run(argv: Sequence[str] | None = None) -> int:
    """Parse the arguments, time everything and write the record."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=200, help="repeats at 128 px (default 200)")
    ap.add_argument(
        "--repeats-512", type=int, default=None, help="repeats at 512 px (default repeats / 5)"
    )
    ap.add_argument("--out", default=str(RESULTS / NAME), help=f"default results/{NAME}")
    args = ap.parse_args(argv)
    if args.repeats < 1:
        raise ConfigurationError(f"--repeats must be >= 1, got {args.repeats}")
    repeats_512 = args.repeats_512 if args.repeats_512 is not None else max(1, args.repeats // 5)
    if repeats_512 < 1:
        raise ConfigurationError(f"--repeats-512 must be >= 1, got {repeats_512}")
    out = check_out_dir(args.out)
    load_before = os.getloadavg()
    rows: list[dict[str, Any]] = []
    defaults = EndoscopeOptics()
    all_on = EndoscopeOptics(smoke_density_per_m=10.0)
    for size in SIZES:
        repeats = args.repeats if size == 128 else repeats_512
        ms = _time_optics(size, repeats, defaults, all_on)
        ms.update(_tissue_renders(size, repeats))
        for what, value in ms.items():
            rows.append({"size_px": size, "what": what, "unit": "ms", "median": value})
        for variant in ("optics (defaults)", "optics (all on)"):
            rows.append(
                {
                    "size_px": size,
                    "what": f"{variant} / copy",
                    "unit": "x",
                    "median": ms[variant] / ms["copy"],
                }
            )
            rows.append(
                {
                    "size_px": size,
                    "what": f"(render + {variant}) / render",
                    "unit": "x",
                    "median": (ms["render"] + ms[variant]) / ms["render"],
                }
            )
        for cells in (48, 24):
            rows.append(
                {
                    "size_px": size,
                    "what": f"cavity floor ({cells} cells) / flat patch (render)",
                    "unit": "x",
                    "median": ms[f"cavity floor ({cells} cells)"] / ms["flat patch"],
                }
            )
        print(f"{size} px done", file=sys.stderr)
    record = {
        "meta": {
            "command": command_line(),
            "commit": git_commit(),
            "machine": machine(),
            "load_average_before": [round(v, 2) for v in load_before],
            "load_average_after": [round(v, 2) for v in os.getloadavg()],
            "date": time.strftime("%Y-%m-%d"),
            "repeats": {"128": args.repeats, "512": repeats_512},
        },
        "rows": rows,
    }
    atomic_write_text(out / f"{NAME}.json", json.dumps(record, indent=1) + "\n")
    meta = record["meta"]
    md = [
        f"# {NAME}\n\nCommand: `{meta['command']}`  \nCommit: `{meta['commit']}`; machine: "
        f"{meta['machine']['platform']}, {meta['machine']['cpu_count']} CPUs, {meta['date']}; "
        f"load average before/after: {meta['load_average_before']} / "
        f"{meta['load_average_after']}\n",
        "| size | what | median |",
        "|---:|---|---:|",
    ]
    md += [f"| {r['size_px']} px | {r['what']} | {r['median']:.3f} {r['unit']} |" for r in rows]
    text = "\n".join(md) + "\n"
    atomic_write_text(out / f"{NAME}.md", text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main_guard(run, None))
