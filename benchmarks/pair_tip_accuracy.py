"""Accuracy of ``PairTipTracker`` on the pair's scenario-C frames (128 px) against ground truth.

Usage: ``PYTHONPATH=. python benchmarks/pair_tip_accuracy.py [EPISODES]`` (default 6).

Ten runs, each ``EPISODES`` episodes (seeds 1000, 1001, ...; at most 200 steps)
of recovery (midpoint) and tracking (bimanual and random with the midpoint,
curve with the left focus, random with the right), driven by ``random`` and by
``ibvs-oracle`` (so that the camera's path does not depend on the tracker).
A fresh tracker per episode reads every frame; each instrument whose marker
is in view (``info["instruments"][k]["visible"]``) counts: lost when not
found, otherwise its centre error (px, from ``marker_center_px``) and an
identity swap when the estimate lies nearer the other's marker point.
"""

import sys
import warnings

import gymnasium as gym
import numpy as np

from lapctl.evaluation.controllers import build_controller
from lapctl.vision import PairTipTracker

episodes = int(sys.argv[1]) if len(sys.argv) > 1 else 6
err: list[list[float]] = [[], []]
lost, vis = [0, 0], [0, 0]
swaps = false_found = frames = both = one = 0
kinds = (
    ("recover", "midpoint", None),
    ("track", "midpoint", "bimanual"),
    ("track", "midpoint", "random"),
    ("track", "left", "curve"),
    ("track", "right", "random"),
)
for task, focus, traj in kinds:
    for ctrl in ("random", "ibvs-oracle"):
        eid = "lapctl/LapRecover-v0" if task == "recover" else "lapctl/LapTrack-v0"
        pol, mode = build_controller(
            ctrl, task, "C", env_options={"instruments": 2, "focus": focus}
        )
        kw = {"trajectory": traj} if task == "track" else {}
        env = gym.make(eid, instruments=2, scenario="C", action_mode=mode, focus=focus, **kw)
        for ep in range(episodes):
            obs, info = env.reset(seed=1000 + ep)
            pol.reset(seed=ep)
            tracker = PairTipTracker()
            for _ in range(200):
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    est = tracker.update(obs)
                gts = [
                    (i["visible"], np.asarray(i["marker_center_px"])) for i in info["instruments"]
                ]
                frames += 1
                both += gts[0][0] and gts[1][0]
                one += gts[0][0] != gts[1][0]
                for k in (0, 1):
                    v, c = gts[k]
                    if not v:
                        false_found += est[k].found
                        continue
                    vis[k] += 1
                    if not est[k].found:
                        lost[k] += 1
                        continue
                    d = float(np.linalg.norm(est[k].center - c))
                    err[k].append(d)
                    ov, oc = gts[1 - k]
                    swaps += bool(ov and np.linalg.norm(est[k].center - oc) < d)
                obs, _, term, trunc, info = env.step(pol.act(obs, info))
                if term or trunc:
                    break
        env.close()
print(f"frames {frames}, both visible {both}, one visible {one}")
for k, name in enumerate(("left", "right")):
    e = np.array(err[k])
    print(
        f"{name}: visible {vis[k]}, lost {lost[k]} ({100 * lost[k] / max(vis[k], 1):.1f} %), "
        f"median centre error {np.median(e):.2f} px, p90 {np.percentile(e, 90):.2f} px, "
        f"max {e.max():.1f} px"
    )
print(
    f"identity swaps (nearer the other's marker point): {swaps}; found while not visible: {false_found}"
)
