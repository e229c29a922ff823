"""The action maps refuse what is not an action of their space."""

import numpy as np
import pytest


def test_a_complex_or_boolean_continuous_action_is_refused():
    from lapctl.errors import ActionError
    from lapctl.sim.action_maps import ContinuousActionMap

    amap = ContinuousActionMap()
    # the imaginary part was dropped (a hold) and True read as a full step
    for bad in (np.full(3, 0.5j), np.array([True, False, True])):
        with pytest.raises(ActionError, match="continuous action must be real numbers"):
            amap.delta(bad)
    with pytest.raises(ActionError, match=r"must be 3 numbers in \[-1, 1\], got str"):
        amap.delta("abc")
    assert (
        amap.delta(np.array([1, 0, -1], np.int64)).tolist() == amap.delta([1.0, 0.0, -1.0]).tolist()
    )
