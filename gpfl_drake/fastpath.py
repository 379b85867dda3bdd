"""Exact structured evaluators of a GP posterior mean for the 1 kHz control loop (numpy, no pydrake).

The controllers query the posterior mean at points that share structure:

- GP-FL-DCE needs ``f̂`` at ``(q, 0, 0)``, ``(q, 0, 1_j)`` and ``(q, q̇, 0)``: all share ``q``.
  The SE kernel factors over the input groups, ``k = λ E_q E_q̇ E_q̈``, so ``E_q`` is computed once
  per step and the ``q̇ = 0``, ``q̈ ∈ {0, 1_j}`` factors are constants of the training set.
- The GIP posterior mean is affine in ``q̈`` and its velocity part is a quadratic form, so ĝ, B̂
  and n̂ come from one pass over the training points.

Nothing here is approximate: results equal the plain kernel evaluation to round-off. Training
inputs are centred, scaled and combined with α once, at construction; a step allocates only a few
``[N, n]`` arrays and has no Python loop over training points.
"""

from __future__ import annotations

import numpy as np
import torch

from gpfl_drake.dynamics import DynamicsComponents, estimate_components
from gpfl_drake.kernels import GIP, SquaredExponential


class PlainEvaluator:
    """Fallback for kernels without a structured path: the plain batched evaluation."""

    def __init__(self, model):
        self._model = model

    def inverse_dynamics(self, q, v, vdot):
        return self._model.predict(q, v, vdot)

    def components(self, q, v):
        return estimate_components(self._model.predict, q, v)


class SEEvaluator:
    """Posterior mean of SE GPs over ``x = (q, q̇, q̈)``, factored by input group.

    ``f_i(x) = Σ_n λ_i α_in exp(−½ Σ_d (x_d − X_nd)² / ℓ_id²)``. With ``u = x − μ`` (μ the
    training mean), ``log E_{in} = c_{in} + Σ_d U_nd u_d / ℓ_id² − ½ Σ_d u_d² / ℓ_id²`` per group.
    """

    def __init__(self, kernel: SquaredExponential, X: np.ndarray, alpha: np.ndarray, n: int):
        if kernel.dims != list(range(3 * n)):
            raise ValueError("SEEvaluator needs an SE kernel over all 3n inputs")
        ell = kernel.value("lengthscale").numpy()  # [J, 3n]
        lam = kernel.value("variance").numpy()  # [J]
        self.n = n
        self.mu = X.mean(axis=0)
        U = X - self.mu
        Winv = (1.0 / ell**2).T  # [3n, J]
        self.U = [np.ascontiguousarray(U[:, g * n : (g + 1) * n]) for g in range(3)]  # Q, V, A blocks [N, n]
        self.W = [np.ascontiguousarray(Winv[g * n : (g + 1) * n]) for g in range(3)]  # [n, J]
        self.c = [-0.5 * (Ug**2) @ Wg for Ug, Wg in zip(self.U, self.W)]  # [N, J]
        lam_alpha = (lam[:, None] * alpha).T  # [N, J]
        self.lam_alpha = np.ascontiguousarray(lam_alpha)
        mu_v, mu_a = self.mu[n : 2 * n], self.mu[2 * n :]
        log_v0 = self._log_factor(1, -mu_v)  # q̇ = 0
        log_a0 = self._log_factor(2, -mu_a)  # q̈ = 0
        # P0 = λα E_v(0) E_a(0): weights for ĝ; Pn = λα E_a(0): for n̂; D_ij for B̂.
        self.P0 = np.ascontiguousarray(lam_alpha * np.exp(log_v0 + log_a0))
        self.Pn = np.ascontiguousarray(lam_alpha * np.exp(log_a0))
        D = np.empty((alpha.shape[0], X.shape[0], n))  # [J, N, n]
        for j in range(n):
            aj = -mu_a.copy()
            aj[j] += 1.0
            D[:, :, j] = (lam_alpha * np.exp(log_v0 + self._log_factor(2, aj)) - self.P0).T
        self.D = D

    def _log_factor(self, g: int, u: np.ndarray) -> np.ndarray:
        """``log E`` of input group ``g`` at centred query ``u [n]``, ``[N, J]``."""
        return self.c[g] + self.U[g] @ (u[:, None] * self.W[g]) - 0.5 * (u * u) @ self.W[g]

    def inverse_dynamics(self, q, v, vdot):
        n, mu = self.n, self.mu
        log = self._log_factor(0, q - mu[:n]) + self._log_factor(1, v - mu[n : 2 * n]) + self._log_factor(2, vdot - mu[2 * n :])
        return np.einsum("nj,nj->j", np.exp(log), self.lam_alpha)

    def components(self, q, v):
        n, mu = self.n, self.mu
        log_q = self._log_factor(0, q - mu[:n])
        Eq = np.exp(log_q)
        g = np.einsum("nj,nj->j", Eq, self.P0)
        Eqv = np.exp(log_q + self._log_factor(1, v - mu[n : 2 * n]))
        nvec = np.einsum("nj,nj->j", Eqv, self.Pn)
        M = np.matmul(Eq.T[:, None, :], self.D)[:, 0, :]  # [J, n]
        return DynamicsComponents(M=M, n=nvec, g=g)


class GIPEvaluator:
    """Posterior mean of GIP GPs, using its polynomial structure.

    ``f_i = Σ_n α_in [(σ0_i + Σ_j wa_ij q̈_j A_nj + (V_n·(w1_i∘q̇))(V_n·(w2_i∘q̇))) P_in(q) + V_n·(wf_i∘q̇)]``
    with ``P_in(q) = Π_j φ(q_j)ᵀ diag(W_ij) Φ(Q_nj)``, so with ``R = α ∘ P``:
    ``ĝ = σ0 Σ_n R``, ``B̂ = wa ∘ (R A)``, ``n̂ = ĝ + Σ_n R (V w1 q̇)(V w2 q̇) + F q̇`` and ``f̂ = n̂ + B̂ q̈``.
    """

    def __init__(self, kernel: GIP, X: np.ndarray, alpha: np.ndarray, n: int):
        J = alpha.shape[0]
        self.n = n
        self.alpha = np.ascontiguousarray(alpha)  # [J, N]
        Q, V, A = X[:, :n], X[:, n : 2 * n], X[:, 2 * n :]
        self.A = np.ascontiguousarray(A)
        self.V = np.ascontiguousarray(V)
        self.sigma0 = kernel.acc.value("offset").numpy()  # [J]
        self.wa = kernel.acc.value("weights").numpy()  # [J, n]
        self.w12 = np.concatenate([kernel.vel.value("w1").numpy(), kernel.vel.value("w2").numpy()], axis=0).T  # [n, 2J]
        F = 6
        Phi = np.zeros((n, X.shape[0], F))
        W = np.zeros((n, J, F))
        self._kinds = []
        for j, factor in enumerate(kernel.pos):
            feats = factor.features(torch.from_numpy(Q[:, j])).numpy()
            Phi[j, :, : feats.shape[1]] = feats
            W[j, :, : feats.shape[1]] = factor.feature_weights().numpy()
            self._kinds.append(feats.shape[1])
        self.Phi, self.W = Phi, W
        if kernel.friction is not None:
            wf = kernel.friction.value("weights").numpy()  # [J, n]
            self.Fmat = wf * (self.alpha @ V)  # [J, n]
        else:
            self.Fmat = np.zeros((J, n))

    def _features(self, q):
        out = np.zeros((self.n, 6))
        for j, F in enumerate(self._kinds):
            if F == 6:
                s, c = np.sin(q[j]), np.cos(q[j])
                out[j] = (s, c, 1.0, s * s, s * c, c * c)
            else:
                out[j, :3] = (q[j], 1.0, q[j] * q[j])
        return out

    def _weights(self, q):
        """``R = α ∘ P(q)``, ``[J, N]``."""
        M = self.W * self._features(q)[:, None, :]  # [n, J, 6]
        factors = np.matmul(self.Phi, M.transpose(0, 2, 1))  # [n, N, J]
        P = factors[0]
        for f in factors[1:]:
            P = P * f
        return self.alpha * P.T

    def components(self, q, v):
        J = self.alpha.shape[0]
        R = self._weights(q)
        g = self.sigma0 * R.sum(axis=1)
        M = self.wa * (R @ self.A)
        U = self.V @ (self.w12 * v[:, None])  # [N, 2J]
        vel = np.einsum("jn,nj->j", R, U[:, :J] * U[:, J:])
        nvec = g + vel + self.Fmat @ v
        return DynamicsComponents(M=M, n=nvec, g=g)

    def inverse_dynamics(self, q, v, vdot):
        return self.components(q, v).torque(vdot)


def make_fast_evaluator(model):
    """The structured evaluator for a fitted :class:`~gpfl_drake.gp_model.GPInverseDynamics`."""
    kernel = model.posterior.kernel
    X, alpha, n = model.posterior.X, model.posterior.alpha, model.num_joints
    if isinstance(kernel, GIP):
        return GIPEvaluator(kernel, X, alpha, n)
    if isinstance(kernel, SquaredExponential) and kernel.dims == list(range(3 * n)):
        return SEEvaluator(kernel, X, alpha, n)
    return PlainEvaluator(model)
