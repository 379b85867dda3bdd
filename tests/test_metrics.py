"""Metrics and diagnostics against closed-form values."""

import numpy as np
import pytest

from gpfl_drake.paper.diagnostics import first_exit_time, inertia_eigenvalue_range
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


class _Model:
    """Stand-in with training_inputs and components() whose inertia is a known multiple of the truth."""

    def __init__(self, X, true_model=None, scale=None):
        self.training_inputs = X
        self._true, self._scale = true_model, scale

    def components(self, q, v):
        c = self._true.components(q, v)
        return type(c)(M=c.M @ self._scale, n=c.n, g=c.g)


def test_first_exit_time():
    X = np.zeros((3, 6))
    X[0, :4], X[1, :4] = -1.0, 1.0
    t = np.array([0.0, 0.1, 0.2])
    q = np.array([[0.0, 0.0], [0.5, 0.0], [0.0, 1.5]])
    v = np.zeros((3, 2))
    assert first_exit_time(t, q, v, _Model(X)) == pytest.approx(0.2)
    assert first_exit_time(t[:2], q[:2], v[:2], _Model(X)) is None


def test_inertia_eigenvalues_of_a_scaled_model(exact_model, rng):
    scale = np.diag(np.linspace(0.5, 2.0, 7))
    q = rng.uniform(-1, 1, (3, 7))
    v = rng.normal(size=(3, 7))
    lo, hi = inertia_eigenvalue_range(_Model(None, exact_model, scale), exact_model, q, v)
    # eig(M⁻¹ M S) = eig(S)
    np.testing.assert_allclose(lo, 0.5, rtol=1e-9)
    np.testing.assert_allclose(hi, 2.0, rtol=1e-9)
    lo, hi = inertia_eigenvalue_range(exact_model, exact_model, q, v)
    np.testing.assert_allclose(np.concatenate([lo, hi]), 1.0, rtol=1e-9)


def test_nmse_of_a_constant_target_is_refused():
    with pytest.raises(ValueError, match=r"column\(s\) \[1\] are constant"):
        nmse_percent(np.zeros((3, 2)), np.array([[1.0, 2.0], [2.0, 2.0], [3.0, 2.0]]))


def test_bad_reference_and_config_values_are_named():
    from gpfl_drake.experiments import TrackingConfig, exact_model_controller, run_tracking
    from gpfl_drake.trajectories import PaperReference

    with pytest.raises(TypeError, match="amplitude_rate"):
        PaperReference(np.zeros(7), np.zeros(7), amplitude_rate="fast")
    bad_q0 = TrackingConfig(duration=0.01, q0=np.zeros(6))
    with pytest.raises(ValueError, match="q0 must have shape"):
        run_tracking(exact_model_controller(), bad_q0)
    bad_e0 = TrackingConfig(duration=0.01, initial_error=np.zeros(3))
    with pytest.raises(ValueError, match="initial_error"):
        run_tracking(exact_model_controller(), bad_e0)
