"""Tests of gpfl_drake.metrics against closed-form values."""

import numpy as np
import pytest

from gpfl_drake.metrics import nmse_percent, tracking_metrics


def test_nmse_closed_form():
    target = np.array([[1.0, 0.0], [3.0, 2.0], [5.0, 4.0]])  # variances 8/3 and 8/3
    prediction = target + np.array([[1.0, 0.0], [-1.0, 0.0], [1.0, 2.0]])
    np.testing.assert_allclose(nmse_percent(prediction, target), [100 * 1.0 / (8 / 3), 100 * (4 / 3) / (8 / 3)])
    assert np.all(nmse_percent(target, target) == 0)
    with pytest.raises(ValueError, match="shape"):
        nmse_percent(prediction[:2], target)


def test_tracking_metrics_closed_form():
    t = np.arange(0, 2.001, 0.001)
    e = np.stack([0.1 * np.sin(2 * np.pi * t), np.where(t > 1.5, 0.3, 0.0)], axis=1)
    tau = np.stack([np.full_like(t, -2.0), np.ones_like(t)], axis=1)
    m = tracking_metrics(t, e, tau)
    np.testing.assert_allclose(m["rms_error"][0], 0.1 / np.sqrt(2), rtol=1e-3)
    np.testing.assert_allclose(m["max_error"], [0.1, 0.3], rtol=1e-6)
    np.testing.assert_allclose(m["max_error_after"], [0.1, 0.3], rtol=1e-6)
    assert m["peak_torque"] == [2.0, 1.0] and m["rms_torque"] == [2.0, 1.0]
    assert m["failed"] and m["failure_time"] == pytest.approx(1.5, abs=1.5e-3)
    ok = tracking_metrics(t, e[:, :1], tau[:, :1])
    assert not ok["failed"] and ok["failure_time"] is None
    short = tracking_metrics(t[:500], e[:500], tau[:500])
    assert short["max_error_after"] == [None, None]
    nan = tracking_metrics(t, np.where(t[:, None] > 1.9, np.nan, e * 0), tau)
    assert nan["failed"] and nan["failure_time"] == pytest.approx(1.9, abs=1.5e-3)


def test_nmse_of_a_constant_target_is_refused():
    with pytest.raises(ValueError, match=r"column\(s\) \[1\] are constant"):
        nmse_percent(np.zeros((3, 2)), np.array([[1.0, 2.0], [2.0, 2.0], [3.0, 2.0]]))
