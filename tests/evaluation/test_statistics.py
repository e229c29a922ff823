import pytest
from hypothesis import given
from hypothesis import strategies as st

from lapctl.errors import ConfigurationError
from lapctl.evaluation.statistics import wilson_interval


def test_known_values():
    lo, hi = wilson_interval(4994, 5000)
    assert lo == pytest.approx(0.99739, abs=1e-4) and hi == pytest.approx(0.99945, abs=1e-4)
    assert wilson_interval(0, 1)[0] == 0.0


@given(st.integers(1, 10000).flatmap(lambda n: st.tuples(st.integers(0, n), st.just(n))))
def test_interval_contains_the_estimate(kn):
    k, n = kn
    lo, hi = wilson_interval(k, n)
    assert 0.0 <= lo <= k / n + 1e-12 <= hi + 2e-12 and hi <= 1.0


@pytest.mark.parametrize("k,n", [(-1, 5), (6, 5), (0, 0)])
def test_bad_counts(k, n):
    with pytest.raises(ConfigurationError):
        wilson_interval(k, n)
