"""Render the laparoscope view of each scenario for the docs.

* docs/images/scenarios.png: scenarios A, B and C at 256 px;
* docs/images/scenario_d.png: scenario D at 128 and 512 px, as it is, with
  smoke, and while the second instrument passes in front of the marker.

Run: .venv/bin/python docs/scripts/make_scenario_figures.py [--d-only]
"""

import sys
from pathlib import Path

import gymnasium as gym
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from PIL import Image

import lapctl  # noqa: F401
from lapctl.sim.envs import SCENARIO_D_OPTICS

IMAGES = Path(__file__).resolve().parents[1] / "images"
OUT = IMAGES / "scenarios.png"
OUT_D = IMAGES / "scenario_d.png"
SMOKE_PER_M = 8.0


def scenarios_abc() -> None:
    fig, axes = plt.subplots(1, 3, figsize=(9, 3.3))
    for ax, sc in zip(axes, "ABC", strict=True):
        env = gym.make("lapctl/LapRecover-v0", scenario=sc, image_size=256)
        obs, info = env.reset(seed=4)
        env.close()
        ax.imshow(obs)
        x, y, size = info["features"]
        ax.set_title(f"scenario {sc}\nx={x:+.2f} y={y:+.2f} size={size:.3f}", fontsize=9)
        ax.axis("off")
    fig.tight_layout()
    OUT.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(OUT, dpi=110)
    print(f"wrote {OUT}")


def _occluded_frame(size: int):
    """The tracking task, seed 2, held still: the frame in which the pass hides most of the
    marker while some of it still shows."""
    env = gym.make("lapctl/LapTrack-v0", scenario="D", image_size=size)
    env.reset(seed=2)
    best = None
    for _ in range(60):
        obs, _, _, _, info = env.step(6)
        hidden = info["clutter_occlusion"]
        if hidden < 0.9 and (best is None or hidden > best[1]):
            best = (obs, hidden)
    env.close()
    assert best is not None and best[1] > 0, "the pass of seed 2 no longer hides the marker"
    return best


def scenario_d() -> None:
    smoky = SCENARIO_D_OPTICS.__class__(
        **{**SCENARIO_D_OPTICS.__dict__, "smoke_density_per_m": SMOKE_PER_M}
    )
    fig, axes = plt.subplots(2, 3, figsize=(7.5, 5.4), dpi=100)
    for row, size in zip(axes, (128, 512), strict=True):
        for ax, (name, optics) in zip(
            row[:2], (("clear", None), (f"smoke {SMOKE_PER_M:g} /m", smoky)), strict=True
        ):
            env = gym.make("lapctl/LapRecover-v0", scenario="D", image_size=size, optics=optics)
            obs, info = env.reset(seed=1)
            env.close()
            ax.imshow(obs, interpolation="nearest")
            ax.set_title(f"D {size} px, {name}\n{info['appearance']['tissue_look']}", fontsize=8)
        obs, hidden = _occluded_frame(size)
        row[2].imshow(obs, interpolation="nearest")
        row[2].set_title(f"D {size} px, second instrument\nhides {hidden:.0%} of the marker",
                         fontsize=8)  # fmt: skip
        for ax in row:
            ax.axis("off")
    fig.tight_layout()
    # the sensor noise makes a true-colour PNG large: 256 colours keep it under 300 KB
    fig.canvas.draw()
    image = Image.fromarray(np.asarray(fig.canvas.buffer_rgba())[..., :3])
    image.quantize(256, dither=Image.Dither.NONE).save(OUT_D, optimize=True)
    print(f"wrote {OUT_D} ({OUT_D.stat().st_size // 1024} KB)")


def main() -> None:
    if "--d-only" not in sys.argv:
        scenarios_abc()
    scenario_d()


if __name__ == "__main__":
    main()
