"""gpfl_drake.dynamics: the finiteness check of the control step and check_vector."""

import numpy as np
import pytest

from gpfl_drake.dynamics import all_finite, check_vector


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("where", [0, 3, 6])
def test_all_finite_finds_every_non_finite_entry(bad, where):
    x = np.linspace(-2.0, 2.0, 7)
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
        x = rng.normal(0, 10, 14)
        k = rng.integers(0, 3)
        x[rng.choice(14, k, replace=False)] = rng.choice(specials, k)
        assert all_finite(x) == bool(np.isfinite(x).all()), x


def test_check_vector_names_the_problem():
    assert check_vector([1, 2, 3], 3, "q").dtype == np.float64
    with pytest.raises(ValueError, match=r"q must have shape \(3,\), got \(2,\)"):
        check_vector([1.0, 2.0], 3, "q")
    with pytest.raises(ValueError, match="vdot has non-finite entries"):
        check_vector([1.0, np.nan, 3.0], 3, "vdot")
    assert check_vector([1e200, 1.0, -1e300], 3, "v")[0] == 1e200  # large but finite: kept, not clamped
