"""Track the marker in frames rendered by the simulator and compare with the ground truth.

Run with ``python examples/track_marker.py``. The tracker learns the marker's
colour model from the first frame (the marker is found automatically), then
follows it over a few steps of ``lapctl/LapTrack-v0`` while the instrument
moves and the arm holds, in scenario B (textured tissue). The environment's
``info["features"]`` is the ground truth the tracker's estimate is compared
with: the moments of the marker's visible pixels, which the tracker recovers
to round-off in scenarios A and B (``benchmarks/results/perf_vision.md``).
"""

import gymnasium as gym
import numpy as np

import lapctl  # noqa: F401  (registers the lapctl/... environments)
from lapctl.vision import MarkerTracker

HOLD = 6  # the tracking task's hold action
STEPS = 20


def main() -> None:
    """Render frames, track the marker, print the estimate against the ground truth."""
    env = gym.make("lapctl/LapTrack-v0", scenario="B", trajectory="curve")
    try:
        frame, info = env.reset(seed=0)
        print(f"frame: shape {frame.shape}, dtype {frame.dtype}")
        tracker = MarkerTracker.from_reference(frame)
        width = frame.shape[1]
        errors_px = []
        for step in range(STEPS + 1):
            if step:
                frame, _, terminated, truncated, info = env.step(HOLD)
                if terminated or truncated:
                    break
            est = tracker.update(frame)
            truth = np.asarray(info["features"], dtype=float)
            if not est.found:
                print(f"step {step:2d}: marker lost")
                continue
            error_px = float(np.linalg.norm(est.features[:2] - truth[:2]) * width / 2)
            errors_px.append(error_px)
            if step % 5 == 0:
                print(
                    f"step {step:2d}: estimate x, y, size = {np.round(est.features, 3).tolist()}"
                    f"  truth = {np.round(truth, 3).tolist()}  centre error {error_px:.3f} px"
                    f"  confidence {est.confidence:.2f}"
                )
    finally:
        env.close()
    print(
        f"tracked {len(errors_px)} frames: median centre error {np.median(errors_px):.3f} px, "
        f"max {np.max(errors_px):.3f} px"
    )


if __name__ == "__main__":
    main()
