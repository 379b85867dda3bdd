"""Tests of gpfl_drake.paper.diagnostics against closed-form values: the first exit from the
training box, and the eigenvalues of M⁻¹M̂ for a model whose inertia is a known multiple of Drake's."""

import numpy as np
import pytest

from gpfl_drake.paper.diagnostics import first_exit_time, inertia_eigenvalue_range
from helpers import N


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
    scale = np.diag(np.linspace(0.5, 2.0, N))
    q = rng.uniform(-1, 1, (3, N))
    v = rng.normal(size=(3, N))
    lo, hi = inertia_eigenvalue_range(_Model(None, exact_model, scale), exact_model, q, v)
    # eig(M⁻¹ M S) = eig(S)
    np.testing.assert_allclose(lo, 0.5, rtol=1e-9)
    np.testing.assert_allclose(hi, 2.0, rtol=1e-9)
    lo, hi = inertia_eigenvalue_range(exact_model, exact_model, q, v)
    np.testing.assert_allclose(np.concatenate([lo, hi]), 1.0, rtol=1e-9)
