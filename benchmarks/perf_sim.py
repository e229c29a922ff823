"""Simulator and kinematics speed: env step, render, reset, Pinocchio calls.

``render at start states`` renders the recovery env's start states (the
instrument always in view, as in a benchmark episode) with the shipped
instrument and with the shaft uncut (one section, as before the shaft was cut
into rings), alternately in one run, and counts the channel values in which
the two frames differ.

``steps/s`` counts the random policy's steps (seeded, resets included) per
second of the process's CPU time, one BLAS thread: steps per second per core
(one count per cell, of ``--steps`` steps). With ``--baseline DIR`` (another checkout,
e.g. ``git archive main | tar -x -C DIR``) each count runs in a child process
importing lapctl from its tree, the baseline's and this tree's alternate,
``--rounds`` times, 500 steps each, and the table gives both medians and their
ratio. Scenario D's cells are counted without ``--baseline`` only.

``observation at recovery starts`` times one observation (render, optics,
ground truth) in scenario D and in A at the same recovery start states,
interleaved, and gives D / A.

Everything is measured in one run, so the numbers compare as ratios on this
(shared, noisy) machine. Prints a table and writes
``benchmarks/results/perf_sim/perf_sim.{json,md}`` with the command.

Usage::

    .venv/bin/python benchmarks/perf_sim.py [--steps 300] [--baseline DIR] [--out DIR]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

# steps per second per core: one BLAS thread here and in the child processes
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
from _common import md_table, median_s, page_head, provenance, write_record  # noqa: E402

import lapctl  # noqa: E402, F401
from lapctl.kinematics import CollisionModel, LaparoscopeArm  # noqa: E402

#: The env ids and scenarios whose steps/s are counted (128 px).
_SPS_CELLS = [
    (env_id, scenario)
    for env_id in ("lapctl/LapRecover-v0", "lapctl/LapTrack-v0")
    for scenario in ("A", "B", "C")
]
#: Scenario D's cells, counted without ``--baseline`` only (a baseline may predate D).
_SPS_D_CELLS = [(env_id, "D") for env_id in ("lapctl/LapRecover-v0", "lapctl/LapTrack-v0")]


def _steps_per_s(env_id: str, scenario: str, size: int, steps: int) -> float:
    """Random-policy steps (seeded, resets included) per second of this process's CPU time."""
    env = gym.make(env_id, scenario=scenario, image_size=size)
    env.reset(seed=0)
    env.action_space.seed(0)
    t0 = time.process_time()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset()
    rate = steps / (time.process_time() - t0)
    env.close()
    return rate


def _steps_per_s_in(tree: Path, env_id: str, scenario: str, steps: int) -> float:
    """:func:`_steps_per_s` in a child process that imports lapctl from ``tree``."""
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    env["PYTHONPATH"] = os.pathsep.join([str(tree), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    run = subprocess.run(
        [sys.executable, __file__, "--sps", env_id, scenario, str(steps)],
        capture_output=True,
        text=True,
        env=env,
        cwd=tree,
        timeout=1800,
        check=False,
    )
    if run.returncode != 0:
        raise SystemExit(f"steps/s child in {tree} failed:\n{run.stderr[-2000:]}")
    return float(run.stdout.strip().splitlines()[-1])


def _sps_rows(steps: int, rounds: int, baseline: Path | None) -> list[tuple[str, str, str, float]]:
    """steps/s rows: this tree in this process, or with a baseline both in child processes."""
    here = Path(__file__).resolve().parents[1]
    trees = ([("baseline", baseline)] if baseline is not None else []) + [("this tree", here)]
    rates: dict[tuple[str, str, str], list[float]] = {}
    cells = _SPS_CELLS + (_SPS_D_CELLS if baseline is None else [])
    for _ in range(rounds if baseline is not None else 1):
        for env_id, scenario in cells:
            for label, tree in trees:  # alternately, so that load changes hit both
                rate = (
                    _steps_per_s_in(tree, env_id, scenario, steps)
                    if baseline is not None
                    else _steps_per_s(env_id, scenario, 128, steps)
                )
                rates.setdefault((env_id, scenario, label), []).append(rate)
    rows = []
    for env_id, scenario in cells:
        name = f"{env_id.split('/')[1]} {scenario} 128px steps/s per core"
        medians = {}
        for label, _ in trees:
            medians[label] = float(np.median(rates[(env_id, scenario, label)]))
            rows.append(("steps/s", f"{name}, {label}", "steps/s", medians[label]))
        if baseline is not None:
            ratio = medians["this tree"] / medians["baseline"]
            rows.append(("steps/s", f"{name}, this tree / baseline", "x", ratio))
    return rows


def _uncut_instrument_urdf(tmp: Path) -> Path:
    """A copy of the instrument URDF whose jaw and shaft are single-section cylinders.

    The shaft is one visual there, not the shipped sectors (the scene then draws it whole).
    """
    import re

    from lapctl.assets import INSTRUMENT_URDF
    from lapctl.sim.meshes import INSTRUMENT_MESHES, SHAFT_MESH, cylinder_obj

    text = Path(INSTRUMENT_URDF).read_text()
    mesh_dir = Path(INSTRUMENT_URDF).parent.parent / "meshes"
    (tmp / "meshes").mkdir()
    (tmp / "urdf").mkdir()
    sectors = re.compile(
        r"(\s*)<visual>((?:(?!</visual>).)*?)\.\./meshes/"
        + re.escape(SHAFT_MESH.removesuffix(".obj"))
        + r"_sector\d+\.obj(.*?)</visual>"
    )
    kept = []

    def one_visual(match: re.Match[str]) -> str:
        kept.append(match)
        if len(kept) > 1:
            return ""
        return f"{match[1]}<visual>{match[2]}../meshes/{SHAFT_MESH}{match[3]}</visual>"

    text = sectors.sub(one_visual, text)
    for name, (radius, length, _) in INSTRUMENT_MESHES.items():
        # another file name: PyBullet caches meshes by path
        (tmp / "meshes" / f"uncut_{name}").write_text(cylinder_obj(radius, length))
        text = text.replace(f"../meshes/{name}", f"../meshes/uncut_{name}")
    marker = "marker_disc.obj"
    (tmp / "meshes" / marker).write_text((mesh_dir / marker).read_text())
    path = tmp / "urdf" / "instrument_uncut.urdf"
    path.write_text(text)
    return path


def _render_start_states(n: int) -> list[tuple[str, str, str, float]]:
    """Median render time at ``n`` recovery start states: uncut vs shipped shaft, one run."""
    import tempfile
    from unittest import mock

    import lapctl.sim.scene as scene_module

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        uncut_urdf = _uncut_instrument_urdf(Path(tmp))
        for scenario in ("A", "C"):  # plain tissue: the two scenes paint it the same
            env = gym.make("lapctl/LapRecover-v0", scenario=scenario, image_size=128)
            u = env.unwrapped
            shipped = u._scene
            with mock.patch.object(scene_module, "INSTRUMENT_URDF", uncut_urdf):
                uncut = scene_module.LaparoscopeScene(u.arm, scenario, texture_seed=0)
            times: dict[str, list[float]] = {"uncut": [], "cut": []}
            differing = 0
            marker_px = []  # the marker's visible pixels: the instrument is on screen
            for seed in range(n):
                _, info = env.reset(seed=seed)
                T = u.arm.camera_pose(u._q)
                uncut.set_q(u._q)
                uncut.set_instrument_pose(info["world_T_instrument"])
                frames = {}
                for name, sc in (("uncut", uncut), ("cut", shipped)):
                    sc.render(T, u.render_camera, reuse=False)  # warm
                    t0 = time.perf_counter()
                    frames[name], mask = sc.render(T, u.render_camera, reuse=False)
                    times[name].append(time.perf_counter() - t0)
                marker_px.append(int(mask.sum()))
                differing += int((frames["uncut"] != frames["cut"]).sum())
            uncut.close()
            env.close()
            what = f"render at start states, {scenario} 128px ({n} states)"
            t_uncut, t_cut = (float(np.median(times[k]) * 1e3) for k in ("uncut", "cut"))
            size = n * 128 * 128 * 3
            rows += [
                ("render", f"{what}, shaft uncut (before)", "ms", t_uncut),
                ("render", f"{what}, shaft cut (shipped)", "ms", t_cut),
                ("render", f"{what}, speed-up", "x", t_uncut / t_cut),
                ("render", f"{what}, channel values that differ (of {size})", "", float(differing)),
                # in C the marker is hidden, so 0 there; in A it shows the instrument is drawn
                ("render", f"{what}, marker pixels (mean)", "px", float(np.mean(marker_px))),
            ]
    return rows


def _observation_d_vs_a(n: int, repeats: int = 5) -> list[tuple[str, str, str, float]]:
    """Observation cost (render, optics, ground truth) in D and in A at 128 px, interleaved.

    At ``n`` recovery start states of each scenario (seeds 0..n-1), with the
    scene's stored frames forgotten before each call (a step in D always draws:
    the tissue breathes); per state the least of ``repeats`` calls.
    """
    envs = {sc: gym.make("lapctl/LapRecover-v0", scenario=sc, image_size=128) for sc in ("A", "D")}
    times: dict[str, list[float]] = {sc: [] for sc in envs}
    try:
        for seed in range(n):
            best = {sc: float("inf") for sc in envs}
            for env in envs.values():
                env.reset(seed=seed)
            for _ in range(repeats):
                for sc, env in envs.items():
                    u = env.unwrapped
                    forget = getattr(u._scene, "_forget_frames", None)
                    if forget is not None:
                        forget()
                    t0 = time.perf_counter()
                    u._observe()
                    best[sc] = min(best[sc], time.perf_counter() - t0)
            for sc in envs:
                times[sc].append(best[sc])
    finally:
        for env in envs.values():
            env.close()
    a, d = (float(np.median(times[sc]) * 1e3) for sc in ("A", "D"))
    what = f"observation at recovery starts, 128px ({n} states)"
    return [
        ("observation", f"{what}, A", "ms", a),
        ("observation", f"{what}, D (optics included)", "ms", d),
        ("observation", f"{what}, D / A", "x", d / a),
    ]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--start-states", type=int, default=50)
    ap.add_argument("--out", default="benchmarks/results/perf_sim")
    ap.add_argument(
        "--sps-steps", type=int, help="steps per steps/s count (500 with --baseline, else --steps)"
    )
    ap.add_argument("--rounds", type=int, default=3, help="steps/s counts per tree (--baseline)")
    ap.add_argument("--baseline", type=Path, help="another checkout to count steps/s beside")
    ap.add_argument("--sps", nargs=3, metavar=("ENV", "SCENARIO", "STEPS"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.sps:  # a child of _steps_per_s_in
        print(_steps_per_s(args.sps[0], args.sps[1], 128, int(args.sps[2])))
        return
    if args.baseline is not None and not (args.baseline / "lapctl" / "__init__.py").is_file():
        ap.error(f"--baseline {args.baseline} holds no lapctl package")
    sps_steps = args.sps_steps or (500 if args.baseline is not None else args.steps)
    rows = _sps_rows(sps_steps, args.rounds, args.baseline)
    arm = LaparoscopeArm()
    cm = CollisionModel(arm)
    rng = np.random.default_rng(0)
    qs = rng.uniform(arm.lower, arm.upper, size=(args.steps, 4))
    it = iter(np.tile(qs, (20, 1)))  # the four calls below draw 5 x --steps states each
    for name, fn in (
        ("camera_pose", arm.camera_pose),
        ("camera_jacobian", arm.camera_jacobian),
        ("rcm_error", arm.rcm_error),
        ("coal scope_to_tissue", cm.scope_to_tissue),
    ):
        us = 1e6 * median_s(lambda fn=fn: fn(next(it)), args.steps * 5)
        rows.append(("kinematics", name, "µs", us))
    for env_id, size in (
        ("lapctl/LapRecover-v0", 128),
        ("lapctl/LapRecover-v0", 512),
        ("lapctl/LapTrack-v0", 128),
    ):
        for scenario in ("A", "B"):
            env = gym.make(env_id, scenario=scenario, image_size=size)
            env.reset(seed=0)
            env.action_space.seed(0)
            step_t, reset_t = [], []
            for _ in range(args.steps):
                a = env.action_space.sample()
                t0 = time.perf_counter()
                _, _, term, trunc, _ = env.step(a)
                step_t.append(time.perf_counter() - t0)
                if term or trunc:
                    t0 = time.perf_counter()
                    env.reset()
                    reset_t.append(time.perf_counter() - t0)
            u = env.unwrapped
            T = u.arm.camera_pose(u._q)
            render_ms = 1e3 * median_s(
                lambda u=u, T=T: u._scene.render(T, u.render_camera, reuse=False), 50
            )
            env.close()
            name = f"{env_id.split('/')[1]} {scenario} {size}px"
            rows.append(("env", f"{name} step", "ms", float(np.median(step_t) * 1e3)))
            rows.append(("env", f"{name} render only", "ms", render_ms))
            if reset_t:
                rows.append(("env", f"{name} reset", "ms", float(np.median(reset_t) * 1e3)))
    rows += _render_start_states(args.start_states)
    rows += _observation_d_vs_a(args.start_states)
    meta = {
        **provenance(),
        "baseline": None if args.baseline is None else str(args.baseline),
        "date": time.strftime("%Y-%m-%d"),
    }
    page = page_head("perf_sim", meta, meta["date"]) + md_table(
        "group | what | median", (f"{g} | {w} | {v:.2f} {un}" for g, w, un, v in rows)
    )
    keys = ("group", "what", "unit", "median")
    write_record(
        Path(args.out) / "perf_sim",
        {"meta": meta, "rows": [dict(zip(keys, r, strict=True)) for r in rows]},
        page,
    )


if __name__ == "__main__":
    main()
