"""Tests of gpfl_drake.dynamics: the finiteness check of the control step, check_vector, and the
component estimates of eq. 8-10 on a known affine model."""

import numpy as np
import pytest

from gpfl_drake.dynamics import all_finite, check_vector, estimate_components
from helpers import N


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("where", [0, N // 2, N - 1])
def test_all_finite_finds_every_non_finite_entry(bad, where):
    x = np.linspace(-2.0, 2.0, N)
    assert all_finite(x)
    x[where] = bad
    assert not all_finite(x)
    assert all_finite(x) == bool(np.isfinite(x).all())


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
def test_all_finite_is_not_fooled_by_overflow_of_its_shortcut():
    big = np.finfo(float).max
    x = np.array([big, big, 1e300, 0.0])  # the sum overflows to inf, though every entry is finite
    assert all_finite(x)
    x[1] = np.nan
    assert not all_finite(x)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # inf + (-inf) in the sum
def test_all_finite_matches_numpy_on_random_vectors():
    rng = np.random.default_rng(3)
    specials = np.array([np.nan, np.inf, -np.inf, 1e160, -1e308, np.finfo(float).max, 0.0, 5e-324])
    for _ in range(500):
        x = rng.normal(0, 10, 2 * N)  # a state [q, v]
        k = rng.integers(0, 3)
        x[rng.choice(2 * N, k, replace=False)] = rng.choice(specials, k)
        assert all_finite(x) == bool(np.isfinite(x).all()), x


def test_check_vector_names_the_problem():
    assert check_vector([1, 2, 3], 3, "q").dtype == np.float64
    with pytest.raises(ValueError, match=r"q must have shape \(3,\), got \(2,\)"):
        check_vector([1.0, 2.0], 3, "q")
    with pytest.raises(ValueError, match="vdot has non-finite entries"):
        check_vector([1.0, np.nan, 3.0], 3, "vdot")
    assert check_vector([1e200, 1.0, -1e300], 3, "v")[0] == 1e200  # large but finite: kept, not clamped


def test_components_plain_orientation_on_a_known_affine_model():
    """estimate_components (behind components_plain) on f(q, v, a) = B a + h(q, v) with B not symmetric."""
    B = np.array([[2.0, -1.0, 0.5], [3.0, 1.0, 0.0], [-4.0, 0.25, 6.0]])

    def f(Q, V, A):
        return A @ B.T + np.sin(Q) + V**2 + 1.5

    q, v = np.array([0.1, -0.7, 2.0]), np.array([0.3, -1.2, 0.0])
    c = estimate_components(f, q, v)
    np.testing.assert_allclose(c.M, B, rtol=0, atol=1e-15)
    np.testing.assert_allclose(c.g, np.sin(q) + 1.5, rtol=0, atol=1e-15)
    np.testing.assert_allclose(c.n, np.sin(q) + v**2 + 1.5, rtol=0, atol=1e-15)
    np.testing.assert_allclose(c.torque(np.array([1.0, 2.0, 3.0])), f(q[None], v[None], np.array([[1.0, 2.0, 3.0]]))[0], atol=1e-14)
