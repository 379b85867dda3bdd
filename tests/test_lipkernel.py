"""The compiled LIP pass (gpfl_drake.fastpath._lipkernel, through LIPEvaluator): the posterior mean
of the torch closed form (itself checked against autograd in test_lip.py) at random points, for
revolute and prismatic joints, friction included; GP-FL-DCE's torque is the mean at the commanded
acceleration, and a controller built on a LIP model commands it."""

import numpy as np
import pytest
import torch

from gpfl_drake.dynamics import estimate_components
from gpfl_drake.fastpath import LIPEvaluator
from gpfl_drake.lip import LIPKernel
from gpfl_drake.lip_model import LIPInverseDynamics, LIPPosterior
from gpfl_drake.systems import ModelBasedController
from helpers import controller_torque


def random_model(types, N=40, seed=0):
    kernel = LIPKernel(types)
    g = torch.Generator().manual_seed(seed)
    kernel.load_parameters({k: 0.3 * torch.randn(v.shape, generator=g, dtype=torch.float64) for k, v in kernel.raw.items()})
    n = len(types)
    rng = np.random.default_rng(seed)
    X = np.hstack([rng.uniform(-2, 2, (N, n)), rng.normal(0, 1, (N, n)), rng.normal(0, 3, (N, n))])
    posterior = LIPPosterior(kernel, X, rng.normal(0, 5, (n, N)), noise_var=np.full(n, 0.1))
    return LIPInverseDynamics(posterior, [f"j{k}" for k in range(n)], types)


@pytest.mark.parametrize("types,N", [(("prismatic", "revolute", "revolute", "revolute"), 40), (("revolute",) * 7, 150),
                                     (("revolute", "prismatic"), 64)])
def test_the_compiled_pass_is_the_posterior_mean(types, N):
    """N = 150: two whole blocks of the pass's 64 points and a partial one; 64: exactly one."""
    model = random_model(types, N=N)
    evaluator = model.evaluator()
    assert isinstance(evaluator, LIPEvaluator)
    n = len(types)
    rng = np.random.default_rng(1)
    for _ in range(4):
        q, v, a = rng.uniform(-2, 2, n), rng.normal(0, 1, n), rng.normal(0, 3, n)
        want = model.predict(q, v, a)
        np.testing.assert_allclose(evaluator.inverse_dynamics(q, v, a), want, rtol=1e-11, atol=1e-11 * np.abs(want).max())
        np.testing.assert_array_equal(evaluator.components_torque(q, v, a), evaluator.inverse_dynamics(q, v, a))
        c, plain = evaluator.components(q, v), estimate_components(model.predict, q, v)  # eq. 8-10 on the torch mean
        for name in ("M", "n", "g"):
            np.testing.assert_allclose(getattr(c, name), getattr(plain, name), rtol=1e-9, atol=1e-9 * np.abs(want).max())


def test_a_controller_on_a_lip_model_commands_its_mean_at_the_commanded_acceleration():
    model = random_model(("prismatic", "revolute", "revolute", "revolute"), seed=3)
    rng = np.random.default_rng(4)
    q, v, r, rd, rdd = (rng.normal(0, 0.5, 4) for _ in range(5))
    kp, kd = 100.0, 20.0
    system = ModelBasedController(model, "fl_dce", kp=kp, kd=kd)
    a = rdd + kp * (r - q) + kd * (rd - v)
    np.testing.assert_allclose(controller_torque(system, q, v, r, rd, rdd), model.predict(q, v, a), rtol=1e-10)
