"""The LIP kernel: its closed-form torque and energy covariances against torch's automatic
derivatives of the energy kernel (the Euler-Lagrange operator applied by autograd), for revolute
and prismatic joints, and its bad input."""

import numpy as np
import pytest
import torch
from torch.func import grad, hessian, jacfwd, jacrev

from gpfl_drake.lip import LIPKernel

TYPES = ("prismatic", "revolute", "revolute")


def random_kernel(types, seed=1, friction=True):
    kernel = LIPKernel(types, friction=friction)
    g = torch.Generator().manual_seed(seed)
    kernel.load_parameters({k: 0.3 * torch.randn(v.shape, generator=g, dtype=torch.float64) for k, v in kernel.raw.items()})
    return kernel


def energy_kernels(kernel):
    """k_T and k_U of ``kernel`` written from their definitions, on z = [q, q̇]."""
    n, types = kernel.num_joints, kernel.joint_types
    sig = {k: torch.exp(v) for k, v in kernel.raw.items()}

    def factor(q1, q2, th, kind):
        if kind == "prismatic":
            return th[0] * q1 * q2 + th[2]
        return th[0] * torch.sin(q1) * torch.sin(q2) + th[1] * torch.cos(q1) * torch.cos(q2) + th[2]

    def kT(z1, z2):
        total, index = 0.0, 0
        for j in range(n):
            m = j + 1
            u = (sig["kinetic_velocity"][index : index + m] * z1[n : n + m] * z2[n : n + m]).sum()
            P = 1.0
            for k in range(m):
                P = P * factor(z1[k], z2[k], sig["kinetic_position"][index + k], types[k]) ** 2
            total = total + u * u * P
            index += m
        return total

    def kU(z1, z2):
        P = 1.0
        for k in range(n):
            P = P * factor(z1[k], z2[k], sig["potential"][k], types[k])
        return P

    return kT, kU


def euler_lagrange(f, z, qdd, n):
    """``d/dt ∂f/∂q̇ − ∂f/∂q`` of a scalar function of z = [q, q̇], by autograd."""
    g, H = grad(f)(z), hessian(f)(z)
    return H[n:, :n] @ z[n:] + H[n:, n:] @ qdd - g[:n]


def autograd_torque_covariance(k, x1, x2, n):
    z1, a1, z2, a2 = x1[: 2 * n], x1[2 * n :], x2[: 2 * n], x2[2 * n :]
    F = lambda w1: euler_lagrange(lambda w2: k(w1, w2), z2, a2, n)  # noqa: E731  the operator on x2, per b
    g, H = jacrev(F)(z1), jacfwd(jacrev(F))(z1)
    return (torch.einsum("bac,c->ab", H[:, n:, :n], z1[n:]) + torch.einsum("bac,c->ab", H[:, n:, n:], a1) - g[:, :n].T)


@pytest.mark.parametrize("types,rows", [(TYPES, 2), (("revolute",) * 4, 1), (("prismatic", "prismatic"), 3)])
def test_torque_covariance_is_the_euler_lagrange_operator_on_both_energy_arguments(types, rows):
    kernel = random_kernel(types)
    n = kernel.num_joints
    kT, kU = energy_kernels(kernel)
    g = torch.Generator().manual_seed(2)
    X1, X2 = (torch.randn(m, 3 * n, generator=g, dtype=torch.float64) for m in (rows, 2))
    C = kernel.torque_covariance(X1, X2)
    assert C.shape == (rows, 2, n, n)
    friction = torch.exp(kernel.raw["friction"])
    for i in range(rows):
        for k in range(2):
            want = autograd_torque_covariance(lambda a, b: kT(a, b) + kU(a, b), X1[i], X2[k], n)
            want = want + torch.diag((X1[i, n : 2 * n] * X2[k, n : 2 * n] * friction).sum(-1))
            torch.testing.assert_close(C[i, k], want, rtol=1e-12, atol=1e-12 * float(want.abs().max()))


def test_energy_covariances_are_the_operator_on_the_torque_argument():
    kernel = random_kernel(TYPES)
    n = kernel.num_joints
    kT, kU = energy_kernels(kernel)
    g = torch.Generator().manual_seed(3)
    X1, X2 = (torch.randn(m, 3 * n, generator=g, dtype=torch.float64) for m in (2, 3))
    T, U = kernel.energy_covariance(X1, X2)
    for i in range(2):
        for k in range(3):
            z1, z2, a2 = X1[i, : 2 * n], X2[k, : 2 * n], X2[k, 2 * n :]
            torch.testing.assert_close(T[i, k], euler_lagrange(lambda w: kT(z1, w), z2, a2, n), rtol=1e-12, atol=1e-12)
            # U does not depend on q̇: its operator is −∂/∂q', and cov(U, τ) = ∂k_U/∂q'
            torch.testing.assert_close(U[i, k], -euler_lagrange(lambda w: kU(z1, w), z2, a2, n), rtol=1e-12, atol=1e-12)


def test_the_kinetic_energy_vanishes_at_rest_and_the_gram_matrix_is_a_covariance():
    kernel = random_kernel(("revolute", "prismatic", "revolute", "revolute"), friction=False)
    n = kernel.num_joints
    X = torch.randn(6, 3 * n, generator=torch.Generator().manual_seed(4), dtype=torch.float64)
    rest = X.clone()
    rest[:, n:] = 0.0
    T, _ = kernel.energy_covariance(rest, X)
    assert torch.all(T == 0)
    G = kernel.gram(X)
    torch.testing.assert_close(G, G.T, rtol=1e-12, atol=1e-12 * float(G.abs().max()))
    assert float(torch.linalg.eigvalsh(G).min()) > -1e-9 * float(G.diagonal().max())


def test_bad_kernel_input_is_refused_by_name():
    with pytest.raises(ValueError, match="unknown joint type 'ball'"):
        LIPKernel(("revolute", "ball"))
    with pytest.raises(ValueError, match="at least one joint"):
        LIPKernel(())
    kernel = LIPKernel(TYPES)
    with pytest.raises(ValueError, match="9 columns"):
        kernel.torque_covariance(torch.zeros(2, 8, dtype=torch.float64), torch.zeros(2, 9, dtype=torch.float64))
    with pytest.raises(KeyError, match="unknown LIP hyperparameter 'lengthscale'"):
        kernel.load_parameters({"lengthscale": np.zeros(3)})
    with pytest.raises(ValueError, match="'potential' has shape"):
        kernel.load_parameters({"potential": np.zeros((3, 2))})
    assert LIPKernel.from_spec(kernel.spec()).spec() == kernel.spec()
