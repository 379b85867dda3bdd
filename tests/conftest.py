"""Small shared fixtures for the gpfl_drake tests."""

import numpy as np
import pytest

from gpfl_drake.plant import ExactInverseDynamics, make_controller_plant


@pytest.fixture(scope="session")
def controller_plant():
    """The project's continuous iiwa14 plant with default options (finalized; never mutated)."""
    return make_controller_plant()


@pytest.fixture
def exact_model(controller_plant):
    """Drake's exact inverse dynamics of the default plant (fresh context per test)."""
    return ExactInverseDynamics(controller_plant)


@pytest.fixture
def rng():
    """A fixed-seed generator, so every random draw in a test is reproducible."""
    return np.random.default_rng(20240611)


@pytest.fixture(scope="module")
def single_thread_math():
    """Pin torch (and BLAS via threadpoolctl, if present) to one thread for the GP tests' module.

    The GP tests factor many small (≤ 500²) matrices; on a 2-core machine that is also running
    other work, multi-threaded LAPACK calls spin against each other and run 30-60× slower.
    One thread is also the fastest setting on an idle machine for these sizes.
    """
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover
        threadpool_limits = None
    limiter = threadpool_limits(limits=1) if threadpool_limits is not None else None
    yield
    if limiter is not None:
        limiter.restore_original_limits()
    torch.set_num_threads(previous)
