import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from lapctl.errors import LapctlError
from lapctl.vision import (
    InstrumentTipTracker,
    MarkerTracker,
    fit_ellipse_moments,
)
from lapctl.vision.synthetic import draw_ellipse, draw_instrument, tissue_background

_REF = draw_ellipse(
    tissue_background((32, 32), np.random.default_rng(0)), (15.0, 16.0), 8.0, 6.0, 0.0
)
_TIP_REF, _ = draw_instrument(
    tissue_background((32, 32), np.random.default_rng(0)),
    (16.0, 16.0),
    -2.0,
    jaw_length_px=6,
    width_px=3,
)

frames = st.one_of(
    arrays(np.uint8, st.tuples(st.integers(8, 40), st.integers(8, 40), st.just(3))),
    arrays(np.uint8, st.just((32, 32, 3)), elements=st.sampled_from([0, 1, 13, 64, 128, 217, 255])),
)

SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _check(est) -> None:
    values = [*est.center, *est.features, est.major, est.minor, est.angle, est.confidence, est.mass]
    assert np.all(np.isfinite(values))
    assert est.features.shape == (3,)
    assert 0.0 <= est.confidence <= 1.0
    if not est.found:
        assert est.features.tolist() == [0.0, 0.0, 0.0]


@SETTINGS
@given(frame=frames)
@pytest.mark.filterwarnings("ignore::lapctl.errors.LapctlWarning")  # noise: no distinct target
def test_random_frames_never_raise_other_errors_nor_nan(frame: np.ndarray) -> None:
    for cls, ref in ((MarkerTracker, _REF), (InstrumentTipTracker, _TIP_REF)):
        try:
            tracker = cls.from_reference(frame)
        except LapctlError:
            tracker = cls.from_reference(ref)
        try:
            for _ in range(2):
                _check(tracker.update(frame))
        except LapctlError:
            assert frame.shape != ref.shape and tracker.frame_shape == ref.shape[:2]


@SETTINGS
@given(frame=arrays(np.uint8, st.just((32, 32, 3))), roi=st.tuples(*[st.integers(-40, 40)] * 4))
def test_random_roi_never_raises_other_errors(frame: np.ndarray, roi: tuple) -> None:
    try:
        tracker = MarkerTracker.from_reference(frame, roi)
    except LapctlError:
        return
    _check(tracker.update(frame))
    _check(tracker.update(_REF))


@SETTINGS
@given(
    weights=arrays(
        np.float64,
        st.tuples(st.integers(1, 20), st.integers(1, 20)),
        elements=st.floats(0.0, 1e6, allow_nan=False),
    )
)
def test_fit_on_random_maps_is_finite(weights: np.ndarray) -> None:
    e = fit_ellipse_moments(weights)
    if weights.sum() == 0:
        assert e is None
        return
    assert e is not None
    assert np.all(np.isfinite([*e.center, e.major, e.minor, e.angle]))
    assert 0.0 <= e.minor <= e.major + 1e-9
    h, w = weights.shape
    assert -1e-9 <= e.center[0] <= w - 1 + 1e-9 and -1e-9 <= e.center[1] <= h - 1 + 1e-9


@SETTINGS
@given(
    anything=st.one_of(
        st.none(),
        st.integers(),
        st.text(),
        st.lists(st.integers()),
        arrays(np.int8, st.integers(0, 3)),
    )
)
def test_fit_on_garbage_raises_only_lapctl_errors(anything: object) -> None:
    try:
        fit_ellipse_moments(anything)  # type: ignore[arg-type]
    except LapctlError:
        pass
