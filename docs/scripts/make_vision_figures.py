"""Make the images of docs/concepts/vision.rst: each stage of the vision pipeline.

Usage::

    .venv/bin/python docs/scripts/make_vision_figures.py [--source sim|synthetic]

Writes ``docs/images/vision_pipeline.png`` (frame, probability map with the
search region, CAMShift window, fitted ellipse; scenario B) and
``docs/images/vision_markerless.png`` (scenario C: the jaw's probability map,
the jaw ellipse and the marker-equivalent point). With ``--source sim`` (the
default when the simulator is importable) the frames come from
``lapctl/LapRecover-v0`` at 512 px, seed 3; otherwise from
:mod:`lapctl.vision.synthetic`.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Ellipse as EllipsePatch  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

from lapctl.vision import (  # noqa: E402
    InstrumentGeometry,
    InstrumentTipTracker,
    MarkerTracker,
    backproject,
)
from lapctl.vision.synthetic import degrade, draw_instrument, tissue_background  # noqa: E402

OUT = Path(__file__).resolve().parents[1] / "images"


def sim_frames(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, str]:
    import gymnasium

    import lapctl  # noqa: F401

    frames = []
    for scenario in ("B", "C"):
        env = gymnasium.make("lapctl/LapRecover-v0", scenario=scenario, image_size=512)
        obs0, _ = env.reset(seed=seed)
        obs1, _, _, _, _ = env.step(0)
        frames += [obs0, obs1]
        env.close()
    return (
        frames[0],
        frames[1],
        frames[2],
        frames[3],
        f"simulator, LapRecover-v0, 512 px, seed {seed}",
    )


def synthetic_frames() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, str]:
    rng = np.random.default_rng(0)
    bg = tissue_background((512, 512), rng, textured=True)
    b0, _ = draw_instrument(bg, (230.0, 300.0), -0.6, jaw_length_px=56, width_px=16)
    b1, _ = draw_instrument(bg, (240.0, 296.0), -0.62, jaw_length_px=56, width_px=16)
    plain = tissue_background((512, 512), rng)
    c0, _ = draw_instrument(
        plain, (230.0, 300.0), -0.6, jaw_length_px=56, width_px=16, marker=False
    )
    c1, _ = draw_instrument(
        plain, (240.0, 296.0), -0.62, jaw_length_px=56, width_px=16, marker=False
    )
    return (
        degrade(b0, rng, noise_std=4),
        degrade(b1, rng, noise_std=4),
        degrade(c0, rng, noise_std=4),
        degrade(c1, rng, noise_std=4),
        "synthetic frames (lapctl.vision.synthetic), 512 px",
    )


def _ellipse(ax, est, color: str) -> None:
    ax.add_patch(
        EllipsePatch(
            (est.center[0], est.center[1]),
            est.major,
            est.minor,
            angle=math.degrees(est.angle),
            fill=False,
            color=color,
            lw=1.5,
        )
    )
    ax.plot(est.center[0], est.center[1], "+", color=color, ms=10, mew=1.5)


def _window(ax, window, color: str, ls: str = "-") -> None:
    x, y, w, h = window
    ax.add_patch(Rectangle((x - 0.5, y - 0.5), w, h, fill=False, color=color, lw=1.5, ls=ls))


def _zoom(ax, cx: float, cy: float, pad: float, shape: tuple[int, ...]) -> None:
    h, w = shape[:2]
    pad = min(pad, w / 2, h / 2)
    x0 = min(max(cx - pad, -0.5), w - 0.5 - 2 * pad)
    y0 = min(max(cy - pad, -0.5), h - 0.5 - 2 * pad)
    ax.set_xlim(x0, x0 + 2 * pad)
    ax.set_ylim(y0 + 2 * pad, y0)


def pipeline_figure(ref: np.ndarray, frame: np.ndarray, source: str) -> None:
    tracker = MarkerTracker.from_reference(ref)
    tracker.update(ref)
    last = tracker.window
    assert last is not None
    region = tracker._search_region(last)
    est = tracker.update(frame)
    prob_full = backproject(frame, tracker.model)
    prob_region = backproject(frame, tracker.model, region)
    fig, axes = plt.subplots(1, 4, figsize=(16, 4.4))
    axes[0].imshow(frame)
    axes[0].set_title("1. frame (RGB)")
    axes[1].imshow(prob_full, cmap="gray", vmin=0, vmax=255)
    _window(axes[1], region, "tab:orange", "--")
    axes[1].set_title("2. back-projection (orange: search region)")
    axes[2].imshow(prob_region, cmap="gray", vmin=0, vmax=255)
    _window(axes[2], last, "tab:blue", ":")
    if est.window is not None:
        _window(axes[2], est.window, "tab:cyan")
    axes[2].set_title("3. CAMShift: last (dotted) -> new window")
    axes[3].imshow(frame)
    if est.found:
        _ellipse(axes[3], est, "yellow")
    x, y, s = est.features
    axes[3].set_title(f"4. moment ellipse: x={x:+.3f} y={y:+.3f} size={s:.3f}")
    pad = 3 * max(last[2], last[3])
    cx, cy = est.center if est.found else (256, 256)
    for ax in axes[2:]:
        _zoom(ax, cx, cy, pad, frame.shape)
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(f"Marker tracking, scenario B ({source})", fontsize=11)
    fig.tight_layout()
    fig.savefig(OUT / "vision_pipeline.png", dpi=80)
    plt.close(fig)


def markerless_figure(ref: np.ndarray, frame: np.ndarray, source: str) -> None:
    jaw_tracker = InstrumentTipTracker.from_reference(ref)
    point_tracker = InstrumentTipTracker.from_reference(ref, geometry=InstrumentGeometry())
    jaw = jaw_tracker.update(frame)
    point = point_tracker.update(frame)
    prob = backproject(frame, jaw_tracker.model)
    fig, axes = plt.subplots(1, 3, figsize=(12, 4.4))
    axes[0].imshow(frame)
    axes[0].set_title("1. frame, no marker (scenario C)")
    axes[1].imshow(prob, cmap="gray", vmin=0, vmax=255)
    axes[1].set_title("2. back-projection of the jaw's grey")
    axes[2].imshow(frame)
    if jaw.found:
        _ellipse(axes[2], jaw, "yellow")
    if point.found:
        _ellipse(axes[2], point, "cyan")
    axes[2].set_title("3. jaw ellipse (yellow), marker-equivalent (cyan)")
    if jaw.found:
        pad = 2.5 * jaw.major
        for ax in axes[1:]:
            _zoom(ax, jaw.center[0], jaw.center[1], pad, frame.shape)
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(f"Marker-less tip tracking ({source})", fontsize=11)
    fig.tight_layout()
    fig.savefig(OUT / "vision_markerless.png", dpi=80)
    plt.close(fig)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--source", choices=("sim", "synthetic"), default=None)
    p.add_argument("--seed", type=int, default=3)
    args = p.parse_args()
    source = args.source
    if source is None:
        try:
            import gymnasium

            import lapctl  # noqa: F401

            gymnasium.make("lapctl/LapRecover-v0").close()
            source = "sim"
        except Exception:  # noqa: BLE001
            source = "synthetic"
    b0, b1, c0, c1, label = sim_frames(args.seed) if source == "sim" else synthetic_frames()
    OUT.mkdir(parents=True, exist_ok=True)
    pipeline_figure(b0, b1, label)
    markerless_figure(c0, c1, label)
    print(f"wrote {OUT / 'vision_pipeline.png'} and {OUT / 'vision_markerless.png'} from {label}")


if __name__ == "__main__":
    main()
