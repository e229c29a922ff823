"""Measure the reference-region rule of :mod:`lapctl.vision.reference` on the envs' frames.

Not a test: run it by hand (some 2 minutes on one core) to re-derive the numbers that
``lapctl/vision/reference.py`` and ``docs/concepts/vision.rst`` quote::

    python benchmarks/reference_regions.py

Frames: 128 px, tasks recover and track, scenarios A, B, C, 4 seeded episodes of 10
frames with seeded random actions. Regions: the detected marker (A, B) or tip (C), the
same grown to about twice its size, and 20x20 and 5x5 windows on a 27 px grid that keep
clear of the target (with the marker's model, and in C also the tip's).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from lapctl.errors import VisionError
from lapctl.vision import (
    find_instrument_tip,
    find_marker,
    instrument_color_model,
    marker_color_model,
)
from lapctl.vision.frames import clip_window
from lapctl.vision.reference import (
    MAX_COVERAGE,
    MAX_SPILL,
    MIN_FILL,
    MIN_HITS,
    RegionContrast,
    region_contrast,
)


def frames(task: str, scen: str, n_eps: int = 4, steps: int = 10) -> list[np.ndarray]:
    from lapctl.task import make_env  # PyBullet only when run

    out = []
    env = make_env(task, scen, image_size=128, max_steps=steps + 1)
    for ep in range(n_eps):
        env.action_space.seed(ep)
        obs, _ = env.reset(seed=ep)
        out.append(obs)
        for _ in range(steps - 1):
            obs, _, term, trunc, _ = env.step(env.action_space.sample())
            out.append(obs)
            if term or trunc:
                break
    env.close()
    return out


def overlaps(a: tuple[int, ...], b: tuple[int, ...]) -> bool:
    return not (
        a[0] + a[2] <= b[0] or b[0] + b[2] <= a[0] or a[1] + a[3] <= b[1] or b[1] + b[3] <= a[1]
    )


def main() -> None:
    res: dict[str, list[Any]] = {"target": [], "loose": [], "bg": []}
    for task in ("recover", "track"):
        for scen in "ABC":
            finder, factory = (
                (find_marker, marker_color_model)
                if scen != "C"
                else (find_instrument_tip, instrument_color_model)
            )
            for f in frames(task, scen):
                try:
                    t = finder(f)
                except VisionError:
                    t = None
                if t is not None:
                    res["target"].append((task, scen, t, region_contrast(f, factory(f, t), t)))
                    x, y, w, h = t
                    loose = clip_window(
                        (x - w // 2 - 2, y - h // 2 - 2, 2 * w + 4, 2 * h + 4), f.shape
                    )
                    res["loose"].append(
                        (task, scen, loose, region_contrast(f, factory(f, loose), loose))
                    )
                for size in (20, 5):
                    for x in range(0, 128 - size + 1, 27):
                        for y in range(0, 128 - size + 1, 27):
                            r = (x, y, size, size)
                            if t is not None and overlaps(
                                r, (t[0] - 2, t[1] - 2, t[2] + 4, t[3] + 4)
                            ):
                                continue
                            for fac in dict.fromkeys((marker_color_model, factory)):
                                try:
                                    c = region_contrast(f, fac(f, r), r)
                                except VisionError:
                                    continue  # no pixel passes the model's mask: refused already
                                res["bg"].append((task, scen, r, fac.__name__, c))

    def accepted(c: RegionContrast) -> bool:
        return (
            c.coverage <= MAX_COVERAGE
            and c.hits >= MIN_HITS
            and c.fill >= MIN_FILL
            and c.spill <= MAX_SPILL
        )

    for kind in ("target", "loose"):
        cs = [r[-1] for r in res[kind]]
        print(
            f"{kind}: n={len(cs)} refused {sum(not accepted(c) for c in cs)}; coverage max {max(c.coverage for c in cs):.3f} "
            f"hits min {min(c.hits for c in cs)} fill min {min(c.fill for c in cs):.3f} spill max {max(c.spill for c in cs):.4f} "
            f"inside/outside min {min(c.inside / max(c.outside, 1e-9) for c in cs):.1f}"
        )
    bg = [r for r in res["bg"]]
    print(
        f"background: n={len(bg)} accepted {sum(accepted(r[-1]) for r in bg)}; coverage > {MAX_COVERAGE}: "
        f"{sum(r[-1].coverage > MAX_COVERAGE for r in bg)}; by scenario accepted: "
        + ", ".join(
            f"{s} {sum(accepted(r[-1]) for r in bg if r[1] == s)}/{sum(1 for r in bg if r[1] == s)}"
            for s in "ABC"
        )
    )
    print(
        f"  inside/outside max {max(r[-1].inside / max(r[-1].outside, 1e-9) for r in bg if r[-1].hits >= MIN_HITS):.1f}"
    )
    acc = [r for r in bg if accepted(r[-1])]
    print(
        "  accepted sizes:", sorted({r[2][2] for r in acc}), "models:", sorted({r[3] for r in acc})
    )


if __name__ == "__main__":
    main()
