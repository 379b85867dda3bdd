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
