import math

import numpy as np
import pytest

from lapctl.camera import CameraIntrinsics
from lapctl.vision import InstrumentEstimate, MarkerTracker
from lapctl.vision.synthetic import MARKER_RGB, degrade, draw_ellipse, tissue_background


def _path(k: int, n: int) -> tuple[tuple[float, float], float, float]:
    s = n / 128
    center = (64 * s + 30 * s * math.cos(k / 10), 64 * s + 25 * s * math.sin(k / 7))
    major = 19 * s * (1 + 0.3 * math.sin(k / 9))
    return center, major, k / 5


def _sequence(n: int, textured: bool, seed: int, frames: int = 40):
    rng = np.random.default_rng(seed)
    bg = tissue_background((n, n), rng, textured=textured)
    out = []
    for k in range(frames):
        center, major, angle = _path(k, n)
        f = draw_ellipse(bg, center, major, 0.6 * major, angle, MARKER_RGB)
        out.append((degrade(f, rng, noise_std=6.0, blur_sigma=0.7 * n / 128), center, major))
    return out


@pytest.mark.parametrize(("n", "textured"), [(128, False), (128, True), (512, True)])
def test_moving_marker_noise_blur_texture(n: int, textured: bool) -> None:
    seq = _sequence(n, textured, seed=3)
    tracker = MarkerTracker.from_reference(seq[0][0])
    errors, size_errors = [], []
    for frame, center, major in seq[1:]:
        est = tracker.update(frame)
        assert est.found
        errors.append(math.hypot(est.center[0] - center[0], est.center[1] - center[1]))
        size_errors.append(abs(est.major / major - 1))
    assert np.median(errors) < 1.0
    assert np.median(size_errors) < 0.06


def test_features_follow_the_camera_convention() -> None:
    frame, center, major = _sequence(128, False, seed=1, frames=1)[0]
    est = MarkerTracker.from_reference(frame).update(frame)
    cam = CameraIntrinsics(128, 128)
    np.testing.assert_allclose(est.features[:2], cam.pixels_to_features(est.center))
    assert est.features[2] == pytest.approx(est.major / 128)
    assert est.features.shape == (3,)
    assert est.window is not None and est.minor <= est.major
    assert 0.5 < est.confidence <= 1.0
    with pytest.raises(ValueError):
        est.features[0] = 1.0  # read-only


def test_lost_track_and_reacquisition() -> None:
    rng = np.random.default_rng(5)
    bg = tissue_background((128, 128), rng, textured=True)
    with_marker = degrade(draw_ellipse(bg, (40.0, 50.0), 18.0, 12.0, 0.3), rng, noise_std=5)
    tracker = MarkerTracker.from_reference(with_marker)
    assert tracker.update(with_marker).found
    for _ in range(3):
        est = tracker.update(degrade(bg, rng, noise_std=5))
        assert not est.found
        assert est.features.tolist() == [0.0, 0.0, 0.0]
        assert np.all(np.isfinite(est.center))
        assert tracker.lost
    assert tracker.lost_frames == 3
    # the marker comes back far from where it was lost: the global search finds it
    back = degrade(draw_ellipse(bg, (100.0, 95.0), 15.0, 10.0, -0.5), rng, noise_std=5)
    est = tracker.update(back)
    assert est.found
    assert math.hypot(est.center[0] - 100.0, est.center[1] - 95.0) < 1.0
    assert not tracker.lost and tracker.lost_frames == 0


def test_jump_beyond_search_region_is_recovered_in_the_same_frame() -> None:
    bg = tissue_background((128, 128), np.random.default_rng(0))
    tracker = MarkerTracker.from_reference(draw_ellipse(bg, (20.0, 20.0), 12.0, 9.0, 0.0))
    est = tracker.update(draw_ellipse(bg, (105.0, 100.0), 12.0, 9.0, 0.0))
    assert est.found
    assert math.hypot(est.center[0] - 105.0, est.center[1] - 100.0) < 0.5


def test_local_search_ignores_a_distant_distractor() -> None:
    bg = tissue_background((128, 128), np.random.default_rng(0))
    ref = draw_ellipse(bg, (30.0, 30.0), 12.0, 9.0, 0.0)
    tracker = MarkerTracker.from_reference(ref)
    # a bigger marker-coloured blob appears far away; the tracked marker moves a little
    frame = draw_ellipse(
        draw_ellipse(bg, (95.0, 95.0), 30.0, 25.0, 0.0), (32.0, 31.0), 12.0, 9.0, 0
    )
    est = tracker.update(frame)
    assert math.hypot(est.center[0] - 32.0, est.center[1] - 31.0) < 0.5
    # after a reset the global search picks the largest blob
    tracker.reset()
    assert tracker.lost
    est = tracker.update(frame)
    assert math.hypot(est.center[0] - 95.0, est.center[1] - 95.0) < 0.5


def test_explicit_roi_and_reset_to_window() -> None:
    bg = tissue_background((128, 128), np.random.default_rng(0))
    frame = draw_ellipse(
        draw_ellipse(bg, (30.0, 30.0), 12.0, 9.0, 0.0), (95.0, 90.0), 14.0, 9.0, 1.0
    )
    tracker = MarkerTracker.from_reference(frame, roi=(85, 80, 21, 21))
    assert math.hypot(*(tracker.update(frame).center - (95.0, 90.0))) < 0.5
    tracker.reset((22, 22, 16, 16))
    assert math.hypot(*(tracker.update(frame).center - (30.0, 30.0))) < 0.5


def test_partially_visible_marker_is_still_found() -> None:
    bg = tissue_background((128, 128), np.random.default_rng(0))
    tracker = MarkerTracker.from_reference(draw_ellipse(bg, (64.0, 64.0), 16.0, 12.0, 0.0))
    est = tracker.update(draw_ellipse(bg, (2.0, 64.0), 16.0, 12.0, 0.0))
    assert est.found and est.center[0] < 6.0


def test_tiny_speck_is_not_a_marker() -> None:
    bg = tissue_background((128, 128), np.random.default_rng(0))
    tracker = MarkerTracker.from_reference(draw_ellipse(bg, (64.0, 64.0), 16.0, 12.0, 0.0))
    speck = bg.copy()
    speck[10, 10] = MARKER_RGB
    assert not tracker.update(speck).found


def test_not_found_value_is_documented_zeros() -> None:
    est = InstrumentEstimate.not_found()
    assert not est.found and est.window is None
    assert est.center.tolist() == [0.0, 0.0] and est.features.tolist() == [0.0, 0.0, 0.0]
    assert (est.major, est.minor, est.angle, est.confidence, est.mass) == (0.0,) * 5
