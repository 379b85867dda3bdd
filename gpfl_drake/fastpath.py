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

    ``f_i(x) = Σ_n λ_i α_in exp(−½ Σ_d (x_d − X_nd)² / ℓ_id²)``. With ``u = x − μ`` and
    ``U = X − μ`` (μ the training mean) the exponent of each group is
    ``Σ_d W_di (U_nd u_d − ½ U_nd² − ½ u_d²)``, ``W = 1/ℓ²``: one matrix product
    ``[U, −½U², 1] @ [u∘W; W; −½ u²W]`` per step gives every exponent at once.
    GP-FL-DCE shares ``E_q`` across its n + 2 queries; the ``q̇ = 0`` and ``q̈ ∈ {0, 1_j}`` factors
    are training-set constants folded into weight matrices.
    """

    def __init__(self, kernel: SquaredExponential, X: np.ndarray, alpha: np.ndarray, n: int):
        if kernel.dims != list(range(3 * n)):
            raise ValueError("SEEvaluator needs an SE kernel over all 3n inputs")
        ell = kernel.value("lengthscale").numpy()  # [J, 3n]
        lam = kernel.value("variance").numpy()  # [J]
        J, N = alpha.shape
        self.n, self.J = n, J
        self.mu = X.mean(axis=0)
        U = X - self.mu
        self.W = (1.0 / ell**2).T  # [3n, J]
        blocks = []
        for g in range(3):
            Ug = U[:, g * n : (g + 1) * n]
            blocks += [Ug, -0.5 * Ug**2]
        # Z = [Uq, −½Uq², Uv, −½Uv², Ua, −½Ua², 1]  [N, 6n + 1]
        self.Z = np.ascontiguousarray(np.hstack(blocks + [np.ones((N, 1))]))
        self.Zqv = np.ascontiguousarray(np.hstack(blocks[:4] + [np.ones((N, 1))]))  # [N, 4n + 1]
        self.lam_alpha = np.ascontiguousarray((lam[:, None] * alpha).T)  # [N, J]
        # Constant factors at q̇ = 0 and q̈ ∈ {0, 1_j} (exact, from the definition).
        diff_v0 = (0.0 - X[:, n : 2 * n])[:, None, :]  # [N, 1, n]
        Wv, Wa = self.W[n : 2 * n].T, self.W[2 * n :].T  # [J, n]
        log_v0 = -0.5 * np.sum(diff_v0**2 * Wv[None], axis=-1)  # [N, J]
        Aq = X[:, 2 * n :]
        log_a0 = -0.5 * np.sum(Aq[:, None, :] ** 2 * Wa[None], axis=-1)  # [N, J]
        P0 = self.lam_alpha * np.exp(log_v0 + log_a0)  # ĝ weights
        self.Pn = np.ascontiguousarray(self.lam_alpha * np.exp(log_a0))  # n̂ weights (with E_q E_v)
        # f_i(q, 0, 1_j): the q̈ exponent changes by −½ W_a,ij (1 − 2 A_nj).
        shift = -0.5 * Wa[None, :, :] * (1.0 - 2.0 * Aq[:, None, :])  # [N, J, n]
        D = P0[:, :, None] * (np.exp(shift) - 1.0)  # B̂ weights [N, J, n]
        # H[:, i*(n+1)] = P0[:, i];  H[:, i*(n+1)+1+j] = D[:, i, j]
        self.H = np.ascontiguousarray(np.concatenate([P0[:, :, None], D], axis=2).reshape(N, J * (n + 1)))
        self._diag = (np.arange(J), slice(None))

    def _rhs(self, groups) -> np.ndarray:
        """``[u∘W; W; …; −½ Σ u²W]`` for the given (group index, centred query) pairs."""
        rows = []
        const = 0.0
        for g, u in groups:
            Wg = self.W[g * self.n : (g + 1) * self.n]
            rows += [u[:, None] * Wg, Wg]
            const = const - 0.5 * (u * u) @ Wg
        rows.append(np.atleast_2d(const))
        return np.vstack(rows)

    def inverse_dynamics(self, q, v, vdot):
        n, mu = self.n, self.mu
        rhs = self._rhs([(0, q - mu[:n]), (1, v - mu[n : 2 * n]), (2, vdot - mu[2 * n :])])
        return np.einsum("nj,nj->j", np.exp(self.Z @ rhs), self.lam_alpha)

    def components(self, q, v):
        n, J, mu = self.n, self.J, self.mu
        uq, uv = q - mu[:n], v - mu[n : 2 * n]
        Wq, Wv = self.W[:n], self.W[n : 2 * n]
        const_q = -0.5 * (uq * uq) @ Wq
        rhs = np.empty((4 * n + 1, 2 * J))
        rhs[:n, :J] = uq[:, None] * Wq
        rhs[n : 2 * n, :J] = Wq
        rhs[2 * n : 4 * n, :J] = 0.0
        rhs[4 * n, :J] = const_q
        rhs[:n, J:] = rhs[:n, :J]
        rhs[n : 2 * n, J:] = Wq
        rhs[2 * n : 3 * n, J:] = uv[:, None] * Wv
        rhs[3 * n : 4 * n, J:] = Wv
        rhs[4 * n, J:] = const_q - 0.5 * (uv * uv) @ Wv
        E = np.exp(self.Zqv @ rhs)  # [N, 2J]: E_q | E_q E_v
        blocks = (E[:, :J].T @ self.H).reshape(J, J, n + 1)[np.arange(J), np.arange(J)]  # [J, n + 1]
        nvec = np.einsum("nj,nj->j", E[:, J:], self.Pn)
        return DynamicsComponents(M=blocks[:, 1:], n=nvec, g=blocks[:, 0])


class GIPEvaluator:
    """Posterior mean of GIP GPs, using its polynomial structure.

    ``f_i = Σ_n α_in [(σ0_i + Σ_j wa_ij q̈_j A_nj + (V_n·(w1_i∘q̇))(V_n·(w2_i∘q̇))) P_in(q) + V_n·(wf_i∘q̇)]``
    with ``P_in(q) = Π_j φ(q_j)ᵀ diag(W_ij) Φ(Q_nj)``, so with ``R = α ∘ P``:
    ``ĝ = σ0 Σ_n R``, ``B̂ = wa ∘ (R A)``, ``n̂ = ĝ + Σ_n R (V w1 q̇)(V w2 q̇) + F q̇`` and ``f̂ = n̂ + B̂ q̈``.
    One pass over the training points serves ĝ, B̂, n̂ and f̂ alike.
    """

    def __init__(self, kernel: GIP, X: np.ndarray, alpha: np.ndarray, n: int):
        J, N = alpha.shape
        self.n, self.J = n, J
        self.alpha = np.ascontiguousarray(alpha)  # [J, N]
        Q, V, A = X[:, :n], X[:, n : 2 * n], X[:, 2 * n :]
        self.A1 = np.ascontiguousarray(np.hstack([A, np.ones((N, 1))]))  # [N, n + 1]
        self.VT = np.ascontiguousarray(V.T)  # [n, N]
        self.sigma0 = kernel.acc.value("offset").numpy()  # [J]
        self.wa = kernel.acc.value("weights").numpy()  # [J, n]
        self.w12 = np.vstack([kernel.vel.value("w1").numpy(), kernel.vel.value("w2").numpy()])  # [2J, n]
        F = 6
        PhiT = np.zeros((n, F, N))
        W = np.zeros((n, J, F))
        revolute = np.zeros(n, dtype=bool)
        for j, factor in enumerate(kernel.pos):
            feats = factor.features(torch.from_numpy(Q[:, j])).numpy()
            PhiT[j, : feats.shape[1]] = feats.T
            W[j, :, : feats.shape[1]] = factor.feature_weights().numpy()
            revolute[j] = feats.shape[1] == 6
        self.PhiT, self.W = PhiT, W
        self._rev = np.flatnonzero(revolute)
        self._pri = np.flatnonzero(~revolute)
        if kernel.friction is not None:
            wf = kernel.friction.value("weights").numpy()  # [J, n]
            self.Fmat = wf * (self.alpha @ V)  # [J, n]
        else:
            self.Fmat = np.zeros((J, n))

    def _features(self, q):
        """``φ(q_j)`` for every joint ``[n, 6]`` (prismatic rows padded with zeros)."""
        out = np.zeros((self.n, 6))
        s, c = np.sin(q[self._rev]), np.cos(q[self._rev])
        out[self._rev] = np.stack([s, c, np.ones_like(s), s * s, s * c, c * c], axis=1)
        if self._pri.size:
            x = q[self._pri]
            out[self._pri, :3] = np.stack([x, np.ones_like(x), x * x], axis=1)
        return out

    def _weights(self, q):
        """``R = α ∘ P(q)``, ``[J, N]``."""
        M = self.W * self._features(q)[:, None, :]  # [n, J, 6]
        factors = np.matmul(M, self.PhiT)  # [n, J, N]
        P = factors[0]
        for f in factors[1:]:
            P *= f
        P *= self.alpha
        return P

    def components(self, q, v):
        J = self.J
        R = self._weights(q)
        RA = R @ self.A1  # [J, n + 1]: Σ_n R A_n and Σ_n R
        g = self.sigma0 * RA[:, -1]
        M = self.wa * RA[:, :-1]
        U = (self.w12 * v) @ self.VT  # [2J, N]: V w1 q̇ and V w2 q̇ for every output
        vel = np.einsum("jn,jn->j", R * U[:J], U[J:])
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
