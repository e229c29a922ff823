"""Render the laparoscope view of each scenario for the docs (docs/images/scenarios.png).

Run: .venv/bin/python docs/scripts/make_scenario_figures.py
"""

from pathlib import Path

import gymnasium as gym
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

import lapctl  # noqa: F401

OUT = Path(__file__).resolve().parents[1] / "images" / "scenarios.png"


def main() -> None:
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


if __name__ == "__main__":
    main()
