"""Figures of the two-instrument task (docs/concepts/two_instruments.rst).

* docs/images/pair_task.png: a recovery start in scenario A, the tracking start in
  B, and scenario D with its clutter, at 256 px, with the pair's features drawn:
  the two markers, their midpoint, the tolerance box of the midpoint and the
  spread's tolerance band about the image centre;
* docs/images/pair_episode.gif: one ``bimanual`` tracking episode in scenario B
  under a proportional controller on the ground-truth pair features (no
  two-instrument policy is used: the controller lives in this script). Its gain
  matrix is the inverse of the pair features' response to one step of each
  joint, measured at the pair's target.

Run: .venv/bin/python docs/scripts/make_pair_figures.py
"""

from pathlib import Path

import gymnasium as gym
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Circle, Rectangle
from PIL import Image, ImageDraw

import lapctl  # noqa: F401
from lapctl.task import PAIR_TASK

IMAGES = Path(__file__).resolve().parents[1] / "images"
OUT = IMAGES / "pair_task.png"
OUT_GIF = IMAGES / "pair_episode.gif"
TARGET = [[-0.5, 0.0, 0.15], [0.5, 0.0, 0.15]]


def _px(xy, size):
    """Normalised image coordinates to pixels of a ``size``-px image."""
    return (np.asarray(xy) + 1.0) * size / 2 - 0.5


def _draw_pair(ax, info, size):
    half_t = PAIR_TASK.tolerance / 2
    c = _px([0.0, 0.0], size)
    ax.add_patch(
        Rectangle(
            c - half_t[:2] * size / 2, *(half_t[:2] * size), fill=False, ec="w", lw=1, ls="--"
        )
    )
    s0 = PAIR_TASK.target[2]
    for r in (s0 - half_t[2], s0 + half_t[2]):  # the markers' distance from the midpoint
        ax.add_patch(Circle(c, r * size / 2, fill=False, ec="w", lw=0.8, ls=":"))
    pts = [_px(i["features"][:2], size) for i in info["instruments"]]
    (x0, y0), (x1, y1) = pts
    ax.plot([x0, x1], [y0, y1], "y-", lw=1)
    m = _px(info["pair_features"][:2], size)
    ax.plot(*m, "y+", ms=10, mew=2)


def figure() -> None:
    panels = [
        ("recovery start, A", "lapctl/LapRecover-v0", {"scenario": "A"}, 3),
        ("tracking start, B", "lapctl/LapTrack-v0", {"scenario": "B", "trajectory": "bimanual"}, 0),
        ("recovery start, D", "lapctl/LapRecover-v0", {"scenario": "D"}, 5),
    ]
    fig, axes = plt.subplots(1, 3, figsize=(9.6, 3.6))
    for ax, (title, env_id, kwargs, seed) in zip(axes, panels, strict=True):
        env = gym.make(env_id, instruments=2, image_size=256, **kwargs)
        obs, info = env.reset(seed=seed)
        env.close()
        ax.imshow(obs)
        _draw_pair(ax, info, 256)
        mx, my, spread = info["pair_features"]
        ax.set_title(f"{title}\nmx={mx:+.2f} my={my:+.2f} spread={spread:.2f}", fontsize=9)
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(OUT, dpi=100)
    print(f"wrote {OUT}")


def response_matrix() -> np.ndarray:
    """d(pair features) / d(continuous action component), one full step of each at the target."""
    env = gym.make("lapctl/LapRecover-v0", instruments=2, action_mode="continuous")
    _, info = env.reset(seed=0, options={"features": TARGET})
    f0 = info["pair_features"]
    J = np.zeros((3, 3))
    for k in range(3):
        env.reset(seed=0, options={"features": TARGET})
        a = np.zeros(3, dtype=np.float32)
        a[k] = 1.0
        _, _, _, _, info = env.step(a)
        J[:, k] = info["pair_features"] - f0
    env.close()
    return J


def episode_gif(steps: int = 120, gain: float = 0.6) -> None:
    gain_matrix = np.linalg.inv(response_matrix())
    env = gym.make(
        "lapctl/LapTrack-v0",
        instruments=2,
        scenario="B",
        trajectory="bimanual",
        action_mode="continuous",
        image_size=192,
        max_steps=steps,
    )
    obs, info = env.reset(seed=2)
    frames, in_view = [], []
    for _ in range(steps):
        frames.append(_annotate(obs, info))
        in_view.append(info["both_in_view"])
        error = info["pair_features"] - PAIR_TASK.target
        action = np.clip(-gain * gain_matrix @ error, -1.0, 1.0).astype(np.float32)
        if PAIR_TASK.in_tolerance(info["pair_features"]):
            action[:] = 0.0  # hold inside the tolerance box
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    frames.append(_annotate(obs, info))
    env.close()
    frames[0].save(OUT_GIF, save_all=True, append_images=frames[1:], duration=100, loop=0)
    print(f"wrote {OUT_GIF}: {len(frames)} frames, both in view {np.mean(in_view):.0%} of steps")


def _annotate(obs: np.ndarray, info: dict) -> Image.Image:
    img = Image.fromarray(obs)
    d = ImageDraw.Draw(img)
    size = obs.shape[1]
    c = _px([0.0, 0.0], size)
    h = PAIR_TASK.tolerance[0] / 2 * size / 2
    d.rectangle([c[0] - h, c[1] - h, c[0] + h, c[1] + h], outline=(255, 255, 255))
    m = _px(info["pair_features"][:2], size)
    d.line([m[0] - 5, m[1], m[0] + 5, m[1]], fill=(255, 255, 0), width=2)
    d.line([m[0], m[1] - 5, m[0], m[1] + 5], fill=(255, 255, 0), width=2)
    moving = "both in view" if info["both_in_view"] else "one lost"
    d.text((4, 4), f"t={info['step'] / 10:.1f} s  spread={info['pair_features'][2]:.2f}  {moving}")
    return img


if __name__ == "__main__":
    figure()
    episode_gif()
