import pytest
from hypothesis import given
from hypothesis import strategies as st

from lapctl.errors import ConfigurationError
from lapctl.evaluation.statistics import wilson_interval

# (k, n) -> (low, high): the Wilson formula worked out by hand with mpmath at 40 digits,
# z = sqrt(2) erfinv(0.95) = 1.95996398454005423552...
HAND = {
    (9, 10): (0.595849973204762, 0.982123786904927),
    (30, 60): (0.377350242415558, 0.622649757584442),
    (1, 3): (0.0614919447203962, 0.792340399197952),
    (59, 60): (0.911448702724099, 0.997051840205214),
    (4994, 5000): (0.99738422370737, 0.999449916832241),
}


@pytest.mark.parametrize("kn", sorted(HAND))
def test_interior_values_against_hand_values(kn):
    lo, hi = wilson_interval(*kn)
    assert lo == pytest.approx(HAND[kn][0], abs=1e-12)
    assert hi == pytest.approx(HAND[kn][1], abs=1e-12)


def test_all_and_none_hold_the_estimate_exactly_for_every_n_up_to_5000():
    # the defect: wilson_interval(60, 60) gave an upper bound of 0.9999999999999998 < 1.0
    assert wilson_interval(60, 60)[1] == 1.0
    for n in range(1, 5001):
        lo, hi = wilson_interval(n, n)
        assert 0.0 < lo < 1.0 and hi == 1.0, n
        lo, hi = wilson_interval(0, n)
        assert lo == 0.0 and 0.0 < hi < 1.0, n


@given(st.integers(1, 10000).flatmap(lambda n: st.tuples(st.integers(0, n), st.just(n))))
def test_interval_contains_the_estimate(kn):
    k, n = kn
    lo, hi = wilson_interval(k, n)
    assert 0.0 <= lo <= k / n <= hi <= 1.0


def test_confidence_level_widens_the_interval():
    lo90, hi90 = wilson_interval(30, 60, confidence_level=0.90)
    lo95, hi95 = wilson_interval(30, 60)
    assert lo95 < lo90 < 0.5 < hi90 < hi95


@pytest.mark.parametrize("k,n", [(-1, 5), (6, 5), (0, 0)])
def test_bad_counts(k, n):
    with pytest.raises(ConfigurationError):
        wilson_interval(k, n)


@pytest.mark.parametrize("level", [0.0, 1.0, 1.5])
def test_bad_confidence_level(level):
    with pytest.raises(ConfigurationError, match="confidence_level"):
        wilson_interval(3, 5, confidence_level=level)
