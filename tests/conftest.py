"""Shared fixtures of the gpfl_drake tests (helpers they use live in helpers.py)."""

import numpy as np
import pytest

from gpfl_drake.plant import ExactInverseDynamics, make_controller_plant
from helpers import NumpyPosterior, collect_tiny_dataset, one_thread, train_models, train_tiny_model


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
    """Torch and BLAS on one thread for the GP tests' module (see :func:`helpers.one_thread`)."""
    with one_thread():
        yield


@pytest.fixture(scope="session")
def gp_models():
    """SE and GIP models of the iiwa (:func:`helpers.train_models`), trained once per session."""
    with one_thread():
        return train_models()


@pytest.fixture(scope="session")
def gip_posterior(gp_models):
    """The GIP model's posterior written out with numpy (:class:`helpers.NumpyPosterior`)."""
    with one_thread():
        return NumpyPosterior(gp_models["gip"])


@pytest.fixture(scope="session")
def tiny_dataset():
    """1 s of PD data on the iiwa (:func:`helpers.collect_tiny_dataset`)."""
    return collect_tiny_dataset()


@pytest.fixture(scope="session")
def tiny_model(tiny_dataset):
    """A barely trained GIP model for argument checks (:func:`helpers.train_tiny_model`)."""
    with one_thread():
        return train_tiny_model(tiny_dataset)
