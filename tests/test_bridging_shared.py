"""The bridging's derived data, computed once for the corners of one observer file."""

from __future__ import annotations

import numpy as np
import pytest

from gateway.observer import Observer, bridging


def _fresh(observer_file) -> bridging.LossGain:
    """A corner's gain computed from nothing: every shared result forgotten first."""
    bridging._STEADY_STATE.clear()
    bridging._MEMBER_NOISE.clear()
    bridging._discrete_model.cache_clear()
    gain = bridging.loss_gain(Observer(observer_file, kernel="reference"))
    assert gain is not None
    return gain


def test_corners_share_read_only_steady_states_with_the_bits_of_one_computed_alone(
    default_observer,
):
    alone = _fresh(default_observer)
    fl, rr = (bridging.loss_gain(Observer(default_observer, kernel="reference")) for _ in range(2))
    assert fl is not None and rr is not None
    assert fl.P_bar is rr.P_bar and not fl.P_bar.flags.writeable
    for name in ("F", "C", "M", "W", "V", "P_bar", "_L_inv", "_s_bar", "states"):
        np.testing.assert_array_equal(getattr(fl, name), getattr(alone, name), err_msg=name)
    with pytest.raises(ValueError, match="read-only"):
        fl.P_bar[0, 0, 0] = 0.0


def test_a_gap_on_one_corner_leaves_the_other_on_its_designed_gain(default_observer):
    fl, rr = (bridging.loss_gain(Observer(default_observer, kernel="reference")) for _ in range(2))
    assert fl is not None and rr is not None
    before = fl.P_bar.copy()
    fl.gap(20)
    K = fl.gain()
    assert K is not None and fl.active
    assert rr.P is None and not rr.active and rr.gain() is None
    np.testing.assert_array_equal(fl.P_bar, before)  # the shared steady state untouched
    alone = _fresh(default_observer)
    alone.gap(20)
    np.testing.assert_array_equal(alone.gain(), K)  # the same gain as a corner alone
