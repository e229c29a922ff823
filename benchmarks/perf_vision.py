"""Vision pipeline: speed per frame and accuracy, on synthetic frames and in the simulator.

Speed (the issue's target: back-projection + CAMShift + moments <= 0.3 ms per
512x512 frame, median): a textured 512x512 (and 128x128) synthetic sequence of
a moving, resizing marker with noise and blur; per frame we time

* ``core_ms``: the tracked-frame path alone (``CamShiftTracker._track_local``:
  crop of the search region, RGB->HSV, back-projection, CAMShift, moments,
  ellipse), the number the target refers to;
* ``update_ms``: the whole public ``MarkerTracker.update`` call (validation,
  the above, the estimate object);
* ``global_ms``: a global search (``update`` right after ``reset``), what a
  lost frame costs;
* CAMShift's 1 px convergence threshold (the default) against the former
  0.5 px, which never stopped early: ``update`` time and centre error of two
  trackers on the same sequence.

Accuracy on synthetic frames (exact ground truth by area coverage): plain red
("A"), textured tissue ("B") and marker-less ("C", tip tracker against the
jaw centre / against the marker point through ``InstrumentGeometry``).

Accuracy in the simulator (``lapctl/LapRecover-v0``; ``--no-sim`` skips it):
scenarios A, B (``MarkerTracker``) and C (``InstrumentTipTracker`` with
``InstrumentGeometry()``) at 128 and 512 px. Each episode: reset with a seed,
learn the colour model from the reset frame (automatic detection), then
random actions; every frame is compared with ``info['features']``:
centre error in px (feature error times W/2, H/2), size error in % of the
true size, lost rate (frames with ``found=False``), over the frames whose
ground truth is the visible marker (``features_source == 'visible'``) and
over all frames.

Usage::

    .venv/bin/python benchmarks/perf_vision.py [--frames 400] [--episodes 20] \
        [--steps 10] [--seed 0] [--no-sim] [--out benchmarks/results]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from _common import md_table, provenance, write_record

from lapctl.vision import InstrumentGeometry, InstrumentTipTracker, MarkerTracker
from lapctl.vision.synthetic import degrade, draw_ellipse, draw_instrument, tissue_background


def marker_sequence(n_px: int, frames: int, seed: int, textured: bool):
    rng = np.random.default_rng(seed)
    bg = tissue_background((n_px, n_px), rng, textured=textured)
    s = n_px / 128
    out = []
    for k in range(frames):
        c = (64 * s + 30 * s * math.cos(k / 10), 64 * s + 25 * s * math.sin(k / 7))
        major = 19 * s * (1 + 0.3 * math.sin(k / 9))
        f = draw_ellipse(bg, c, major, 0.6 * major, k / 5)
        out.append((degrade(f, rng, noise_std=6.0, blur_sigma=0.7 * s), np.array(c), major))
    return out


def tip_sequence(n_px: int, frames: int, seed: int):
    rng = np.random.default_rng(seed)
    bg = tissue_background((n_px, n_px), rng)
    s = n_px / 128
    out = []
    for k in range(frames):
        tip = np.array([64 * s + 25 * s * math.cos(k / 10), 64 * s + 20 * s * math.sin(k / 7)])
        direction = -2.3 + 0.3 * math.sin(k / 6)
        jaw = 14 * s
        f, jaw_c = draw_instrument(
            bg, tuple(tip), direction, jaw_length_px=jaw, width_px=4 * s, marker=False
        )
        marker = tip + 1.2 * jaw * np.array([math.cos(direction), math.sin(direction)])
        f = degrade(f, rng, noise_std=6.0, blur_sigma=0.7 * s)
        out.append((f, np.array(jaw_c), jaw, marker, 1.6 * 4 * s))
    return out


def timing(n_px: int, frames: int, seed: int) -> dict[str, Any]:
    seq = marker_sequence(n_px, frames, seed, textured=True)
    tracker = MarkerTracker.from_reference(seq[0][0])
    core, update, glob = [], [], []
    # each timing is the first touch of a new frame, as in a live loop: even passes time the
    # core path (then update untimed, to move the window on), odd passes time update alone
    for rep in range(4):
        for frame, _, _ in seq:
            window = tracker.window
            if rep % 2 == 0 and window is not None:
                t0 = time.perf_counter()
                tracker._track_local(frame, window)
                core.append(time.perf_counter() - t0)
                tracker.update(frame)
            else:
                t0 = time.perf_counter()
                tracker.update(frame)
                update.append(time.perf_counter() - t0)
    for frame, _, _ in seq[: max(20, frames // 10)]:
        tracker.reset()
        t0 = time.perf_counter()
        tracker.update(frame)
        glob.append(time.perf_counter() - t0)
    ms = lambda a: 1e3 * float(np.median(a))  # noqa: E731
    return {
        "image_px": n_px,
        "frames_timed": len(update) + len(core),
        "core_ms_median": ms(core),
        "core_ms_p90": 1e3 * float(np.percentile(core, 90)),
        "update_ms_median": ms(update),
        "update_ms_p90": 1e3 * float(np.percentile(update, 90)),
        "global_search_ms_median": ms(glob),
    }


def epsilon_comparison(n_px: int, frames: int, seed: int, rounds: int = 4) -> dict[str, Any]:
    """CAMShift's 1 px convergence threshold (the default) against the former 0.5 px.

    OpenCV stops when the squared whole-pixel shift is below ``round(eps ** 2)``:
    with 0.5 px that is 0, so every frame ran all ``max_iterations``. Two trackers
    from the same reference follow the same textured sequence, their ``update``
    calls interleaved (the order alternating); each frame's centre is compared
    with the exact one.
    """
    seq = marker_sequence(n_px, frames, seed, textured=True)
    trackers = {
        "eps_1px": MarkerTracker.from_reference(seq[0][0]),
        "eps_0.5px": MarkerTracker.from_reference(seq[0][0]),
    }
    t = trackers["eps_0.5px"]
    # the former setting, set past the constructor (which now refuses it)
    t._criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, t._criteria[1], 0.5)
    times: dict[str, list[float]] = {k: [] for k in trackers}
    errors: dict[str, list[float]] = {k: [] for k in trackers}
    lost = dict.fromkeys(trackers, 0)
    for r in range(rounds):
        for i, (frame, c, _) in enumerate(seq[1:]):
            order = list(trackers) if (i + r) % 2 == 0 else list(trackers)[::-1]
            for name in order:
                t0 = time.perf_counter()
                est = trackers[name].update(frame)
                times[name].append(time.perf_counter() - t0)
                if r == 0:
                    if est.found:
                        errors[name].append(float(np.hypot(*(est.center - c))))
                    else:
                        lost[name] += 1
    out: dict[str, Any] = {"image_px": n_px, "frames": len(seq) - 1, "rounds": rounds}
    for name in trackers:
        out[name] = {
            "update_ms_median": 1e3 * float(np.median(times[name])),
            "update_ms_p90": 1e3 * float(np.percentile(times[name], 90)),
            "centre_err_px_median": float(np.median(errors[name])),
            "centre_err_px_p90": float(np.percentile(errors[name], 90)),
            "lost": lost[name],
        }
    out["time_ratio_1px_over_0.5px"] = (
        out["eps_1px"]["update_ms_median"] / out["eps_0.5px"]["update_ms_median"]
    )
    return out


def synthetic_accuracy(n_px: int, frames: int, seed: int) -> list[dict[str, Any]]:
    cases = []  # (case, tracker, [(frame, true centre, true size), ...])
    for name, textured in (("A-like (plain)", False), ("B-like (textured)", True)):
        seq = marker_sequence(n_px, frames, seed, textured)
        cases.append((name, MarkerTracker.from_reference(seq[0][0]), seq))
    tips = tip_sequence(n_px, frames, seed)
    s = n_px / 128
    geometry = InstrumentGeometry(14 * s, 4 * s, 1.2 * 14 * s, 1.6 * 4 * s)
    for name, geom, truth in (
        ("C-like tip region", None, [(f, jaw_c, jaw) for f, jaw_c, jaw, _, _ in tips]),
        ("C-like marker point", geometry, [(f, m, d) for f, _, _, m, d in tips]),
    ):
        cases.append((name, InstrumentTipTracker.from_reference(tips[0][0], geometry=geom), truth))
    rows = []
    for name, tracker, seq in cases:
        c_err, s_err, lost = [], [], 0
        for frame, centre, size in seq[1:]:
            est = tracker.update(frame)
            if not est.found:
                lost += 1
                continue
            c_err.append(float(np.hypot(*(est.center - centre))))
            s_err.append(100.0 * (est.major / size - 1.0))
        rows.append(_acc_row(name, n_px, c_err, s_err, lost, len(seq) - 1))
    return rows


def _acc_row(name: str, n_px: int, c_err, s_err, lost: int, n: int, **extra) -> dict[str, Any]:
    def stat(a, f):
        return float(f(a)) if len(a) else float("nan")

    return {
        "case": name,
        "image_px": n_px,
        "frames": n,
        "centre_err_px_median": stat(c_err, np.median),
        "centre_err_px_p90": stat(c_err, lambda a: np.percentile(a, 90)),
        "size_err_pct_median": stat(s_err, np.median),
        "size_abs_err_pct_median": stat(np.abs(s_err), np.median),
        "lost_rate": lost / n if n else float("nan"),
        **extra,
    }


def sim_accuracy(
    n_px: int, episodes: int, steps: int, seed: int, scenarios: tuple[str, ...] = ("A", "B", "C")
) -> list[dict[str, Any]]:
    import gymnasium

    import lapctl  # noqa: F401  (registers the envs)
    from lapctl.task import HOLD_ACTION

    rows = []
    for scenario in scenarios:
        # D: the tracking task with the camera held, so that the instrument's own motion,
        # breathing and the second instrument's passes (occlusions) are what the tracker sees
        env = (
            gymnasium.make("lapctl/LapTrack-v0", scenario="D", image_size=n_px)
            if scenario == "D"
            else gymnasium.make("lapctl/LapRecover-v0", scenario=scenario, image_size=n_px)
        )
        env.action_space.seed(seed)
        vis = {"c": [], "s": [], "lost": 0, "n": 0}
        allf = {"c": [], "s": [], "lost": 0, "n": 0}
        ref_failures = 0
        reacquire: list[int] = []  # frames from the marker's reappearance to the first find
        for ep in range(episodes):
            obs, info = env.reset(seed=seed + ep)
            hidden_since: int | None = None  # frames since it was seen again, while not found
            was_visible = True
            try:
                if scenario == "C":
                    tracker = InstrumentTipTracker.from_reference(
                        obs, geometry=InstrumentGeometry()
                    )
                else:
                    tracker = MarkerTracker.from_reference(obs)
            except Exception:  # noqa: BLE001 - counted: automatic detection failed
                ref_failures += 1
                tracker = None
            for _ in range(steps if scenario != "D" else 6 * steps):
                gt = np.asarray(info["features"], dtype=float)
                visible = info.get("features_source") == "visible"
                buckets = [allf] + ([vis] if visible else [])
                est = tracker.update(obs) if tracker is not None else None
                found = est is not None and est.found
                # in view again: at least half the marker seen (a pass in front hides it)
                seen = visible and info.get("marker_visible_fraction", 1.0) >= 0.5
                if seen and not was_visible:
                    hidden_since = 0
                if hidden_since is not None and seen:
                    if found:
                        reacquire.append(hidden_since)
                        hidden_since = None
                    else:
                        hidden_since += 1
                was_visible = seen
                for b in buckets:
                    b["n"] += 1
                    if est is None or not est.found:
                        b["lost"] += 1
                    elif np.all(np.isfinite(gt)):
                        d = (est.features[:2] - gt[:2]) * np.array([n_px / 2, n_px / 2])
                        b["c"].append(float(np.hypot(*d)))
                        b["s"].append(100.0 * (est.features[2] / gt[2] - 1.0))
                action = HOLD_ACTION if scenario == "D" else env.action_space.sample()
                obs, _, term, trunc, info = env.step(action)
                if term or trunc:
                    break
        env.close()
        for label, b in (("visible", vis), ("all", allf)):
            rows.append(
                _acc_row(
                    f"sim {scenario} ({label})",
                    n_px,
                    b["c"],
                    b["s"],
                    b["lost"],
                    b["n"],
                    reference_failures=ref_failures,
                    episodes=episodes,
                    reacquisitions=len(reacquire),
                    reacquire_frames_median=float(np.median(reacquire)) if reacquire else None,
                    reacquire_frames_max=max(reacquire) if reacquire else None,
                )
            )
    return rows


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.3f}"
    return str(v)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=400)
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--steps", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-sim", action="store_true")
    p.add_argument(
        "--accuracy-only", action="store_true", help="skip the timings (a loaded machine)"
    )
    p.add_argument(
        "--scenarios",
        default="A,B,C,D",
        help="simulator scenarios (D: the tracking task, camera held, 6x --steps)",
    )
    p.add_argument("--out", default="benchmarks/results/perf_vision")
    args = p.parse_args()
    sizes = () if args.accuracy_only else (512, 128)
    speed = [timing(n, args.frames, args.seed) for n in sizes]
    epsilon = [epsilon_comparison(n, args.frames, args.seed) for n in sizes]
    synth = [r for n in (128, 512) for r in synthetic_accuracy(n, min(args.frames, 120), args.seed)]
    sim = []
    if not args.no_sim:
        scen = tuple(args.scenarios.split(","))
        sim = [
            r
            for n in (128, 512)
            for r in sim_accuracy(n, args.episodes, args.steps, args.seed, scen)
        ]
    env = {
        "opencv": cv2.__version__,
        "opencv_threads": cv2.getNumThreads(),
        "numpy": np.__version__,
    }
    result = {
        **provenance(**env),
        "speed": speed,
        "camshift_epsilon": epsilon,
        "synthetic": synth,
        "sim": sim,
        "sim_note": "simulator figures skipped (--no-sim)" if args.no_sim else "",
    }
    f = _fmt
    lines = [
        "# Vision pipeline: speed and accuracy",
        "",
        f"Command: `{result['command']}`",
        "",
    ]
    if speed:
        lines += [
            "## Speed (textured synthetic sequence, moving and resizing marker, noise and blur)",
            "",
            "core = crop + RGB->HSV + back-projection + CAMShift + moments + ellipse (the tracked-frame "
            "path); update = the whole `MarkerTracker.update`; global = a frame after `reset()` "
            "(full-frame search). Target: core <= 0.3 ms median at 512x512.",
            "",
            md_table(
                "image | frames timed | core median (ms) | core p90 (ms) | update median (ms) "
                "| update p90 (ms) | global search median (ms)",
                (
                    f"{r['image_px']}x{r['image_px']} | {r['frames_timed']} | "
                    f"{f(r['core_ms_median'])} | {f(r['core_ms_p90'])} | {f(r['update_ms_median'])} | "
                    f"{f(r['update_ms_p90'])} | {f(r['global_search_ms_median'])}"
                    for r in speed
                ),
            ),
            "## CAMShift's convergence threshold: 1 px (the default) against the former 0.5 px",
            "",
            "OpenCV stops when the squared whole-pixel shift is below round(eps^2), so 0.5 px never "
            "stopped early. Two `MarkerTracker`s from the same reference on the same textured "
            "sequence, `update` calls interleaved (order alternating), "
            f"{epsilon[0]['rounds']} passes; centre error on the first pass against the exact centre.",
            "",
            md_table(
                "image | frames | threshold | update median (ms) | update p90 (ms) "
                "| centre err median (px) | centre err p90 (px) | lost",
                (
                    f"{r['image_px']}x{r['image_px']} | {r['frames']} | {label} | "
                    f"{f(e['update_ms_median'])} | {f(e['update_ms_p90'])} | "
                    f"{f(e['centre_err_px_median'])} | {f(e['centre_err_px_p90'])} | {e['lost']}"
                    for r in epsilon
                    for e, label in ((r["eps_1px"], "1 px"), (r["eps_0.5px"], "0.5 px (former)"))
                ),
            ),
            "Time ratio 1 px / 0.5 px (medians): "
            + ", ".join(
                f"{r['image_px']} px {r['time_ratio_1px_over_0.5px']:.2f}" for r in epsilon
            ),
            "",
        ]
    lines += [
        "## Accuracy on synthetic frames (exact ground truth)",
        "",
        "C-like tip region: against the jaw centre and length; C-like marker point: "
        "`InstrumentGeometry` of the synthetic instrument, against the marker point and diameter.",
        "",
    ]
    head = (
        "case | image | frames | centre err median (px) | centre err p90 (px) "
        "| size err median (%) | abs size err median (%) | lost rate"
    )

    def accuracy(r: dict[str, Any]) -> str:
        return (
            f"{r['case']} | {r['image_px']} | {r['frames']} | {f(r['centre_err_px_median'])} | "
            f"{f(r['centre_err_px_p90'])} | {f(r['size_err_pct_median'])} | "
            f"{f(r['size_abs_err_pct_median'])} | {f(r['lost_rate'])}"
        )

    lines.append(md_table(head, map(accuracy, synth)))
    lines += ["## Accuracy in the simulator (`lapctl/LapRecover-v0`, against `info['features']`)"]
    if sim:
        lines += [
            "",
            f"{args.episodes} episodes x up to {args.steps} random steps per scenario and size "
            f"(seeds {args.seed}..{args.seed + args.episodes - 1}). 'visible' = frames whose "
            "ground truth is the visible marker's moments; 'all' = every frame (including a marker "
            "partly outside the image or hidden, where the ground truth is the projected disc). "
            "C: `InstrumentTipTracker` with `InstrumentGeometry()` (marker-equivalent point from "
            "the jaw). D: `lapctl/LapTrack-v0`, the camera held for 6x as many steps (the "
            "instrument's trajectory, breathing, the second instrument passing in front); "
            "'reacquired' = times the marker became visible again after being hidden, and the "
            "frames from then to the tracker's next find (median / max).",
            "",
            md_table(
                head + " | reference detection failures | reacquired | frames to reacquire",
                (
                    f"{accuracy(r)} | {r['reference_failures']} | {r['reacquisitions']} | "
                    f"{f(r['reacquire_frames_median'])} / {f(r['reacquire_frames_max'])}"
                    for r in sim
                ),
            ),
        ]
    else:
        lines += ["", result["sim_note"], ""]
    lines += [f"Environment: {json.dumps(result['machine'])}", ""]
    write_record(Path(args.out) / "perf_vision", result, "\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
