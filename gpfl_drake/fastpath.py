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

An evaluator owns scratch buffers reused across calls: it is not thread-safe. Use one model object
(``GPInverseDynamics.load`` again) per thread when simulating in parallel.
"""

from __future__ import annotations

import numpy as np
import torch

from gpfl_drake._gipkernel import CHUNKS, compiled_pass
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


#: Exponents below this are raised to it before ``exp``: e^−700 ≈ 1e−304 is still a normal float,
#: whereas results in the subnormal range (below about e^−708) make every later operation on them
#: up to 100× slower. The change to any kernel value is below 1e−304 (far under round-off).
_MIN_EXPONENT = -700.0


def _t(a: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(a, dtype=np.float64))


class SEEvaluator:
    """Posterior mean of SE GPs over ``x = (q, q̇, q̈)``, factored by input group.

    ``f_i(x) = Σ_n λ_i α_in exp(−½ Σ_d (x_d − X_nd)² / ℓ_id²)``. With ``u = x − μ`` and
    ``U = X − μ`` (μ the training mean) the exponent of each group is
    ``Σ_d W_di (U_nd u_d − ½ U_nd² − ½ u_d²)``, ``W = 1/ℓ²``: one matrix product
    ``[u∘W; W; −½ u²W]ᵀ @ [U, −½U², 1]ᵀ`` per step gives every exponent at once.
    GP-FL-DCE shares ``E_q`` across its n + 2 queries; the ``q̇ = 0`` and ``q̈ ∈ {0, 1_j}`` factors
    are training-set constants folded into one weight tensor, so ĝ, B̂ and n̂ come from a single
    batched product. Arithmetic in torch (float64, MKL), which runs these shapes 2-3× faster than
    numpy's BLAS.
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
        # Zᵀ rows: Uq, −½Uq², Uv, −½Uv², Ua, −½Ua², 1  → [6n + 1, N]
        self.ZT = _t(np.vstack([b.T for b in blocks] + [np.ones((1, N))]))
        lam_alpha = lam[:, None] * alpha  # [J, N]
        self.lam_alpha = _t(lam_alpha)
        # Constant factors at q̇ = 0 and q̈ ∈ {0, 1_j} (exact, from the definition).
        Wv, Wa = self.W[n : 2 * n].T, self.W[2 * n :].T  # [J, n]
        Vq, Aq = X[:, n : 2 * n], X[:, 2 * n :]
        log_v0 = -0.5 * np.einsum("nd,jd->jn", Vq**2, Wv)  # [J, N]
        log_a0 = -0.5 * np.einsum("nd,jd->jn", Aq**2, Wa)  # [J, N]
        P0 = lam_alpha * np.exp(log_v0 + log_a0)  # ĝ weights (with E_q)
        Pn = lam_alpha * np.exp(log_a0)  # n̂ weights (with E_q E_v)
        # f_i(q, 0, 1_j): the q̈ exponent changes by −½ W_a,ij (1 − 2 A_nj).
        shift = -0.5 * Wa[:, None, :] * (1.0 - 2.0 * Aq[None, :, :])  # [J, N, n]
        D = P0[:, :, None] * np.expm1(shift)  # B̂ weights [J, N, n]
        # H[i] columns: P0_i | D_i (n) | Pn_i  → [J, N, n + 2]
        self.H = _t(np.concatenate([P0[:, :, None], D, Pn[:, :, None]], axis=2))
        self.ZT_qv = torch.cat([self.ZT[: 4 * n], self.ZT[-1:]], dim=0).contiguous()  # [4n + 1, N]
        self._E = torch.empty(2 * J, N, dtype=torch.float64)
        self._rhs_dce = np.zeros((2 * J, 4 * n + 1))

    def inverse_dynamics(self, q, v, vdot):
        n, mu, W = self.n, self.mu, self.W
        u = np.concatenate([q - mu[:n], v - mu[n : 2 * n], vdot - mu[2 * n :]])
        rhs = np.empty((self.J, 6 * n + 1))
        for g in range(3):
            Wg = W[g * n : (g + 1) * n]
            rhs[:, 2 * g * n : (2 * g + 1) * n] = (u[g * n : (g + 1) * n, None] * Wg).T
            rhs[:, (2 * g + 1) * n : (2 * g + 2) * n] = Wg.T
        rhs[:, -1] = -0.5 * (u * u) @ W
        E = torch.mm(torch.from_numpy(rhs), self.ZT).clamp_min_(_MIN_EXPONENT).exp_()
        return (E.mul_(self.lam_alpha)).sum(1).numpy()

    def components(self, q, v):
        n, J, mu = self.n, self.J, self.mu
        uq, uv = q - mu[:n], v - mu[n : 2 * n]
        Wq, Wv = self.W[:n], self.W[n : 2 * n]
        rhs = self._rhs_dce  # rows interleaved per output: (E_q, E_q E_v) of output i at 2i, 2i + 1
        const_q = -0.5 * (uq * uq) @ Wq
        rows_q, rows_qv = rhs[0::2], rhs[1::2]
        rows_q[:, :n] = (uq[:, None] * Wq).T
        rows_q[:, n : 2 * n] = Wq.T
        rows_q[:, 4 * n] = const_q
        rows_qv[:, : 2 * n] = rows_q[:, : 2 * n]
        rows_qv[:, 2 * n : 3 * n] = (uv[:, None] * Wv).T
        rows_qv[:, 3 * n : 4 * n] = Wv.T
        rows_qv[:, 4 * n] = const_q - 0.5 * (uv * uv) @ Wv
        E = torch.mm(torch.from_numpy(rhs), self.ZT_qv, out=self._E).clamp_min_(_MIN_EXPONENT).exp_()
        res = torch.bmm(E.view(J, 2, -1), self.H).numpy()  # [J, 2, n + 2]
        return DynamicsComponents(M=res[:, 0, 1 : n + 1].copy(), n=res[:, 1, n + 1].copy(), g=res[:, 0, 0].copy())


class GIPEvaluator:
    """Posterior mean of GIP GPs, using its polynomial structure.

    ``f_i = Σ_n α_in [(σ0_i + Σ_j wa_ij q̈_j A_nj + (V_n·(w1_i∘q̇))(V_n·(w2_i∘q̇))) P_in(q) + V_n·(wf_i∘q̇)]``
    with ``P_in(q) = Π_j φ(q_j)ᵀ diag(W_ij) φ(Q_nj)``, so with ``R = α ∘ P``:
    ``ĝ = σ0 Σ_n R``, ``B̂ = wa ∘ (R A)``, ``n̂ = ĝ + Σ_n R (V w1 q̇)(V w2 q̇) + F q̇`` and
    ``f̂ = n̂ + B̂ q̈``: one pass over the training points serves ĝ, B̂, n̂ and f̂ alike. The pass is
    one compiled loop (:mod:`gpfl_drake._gipkernel`) that builds the training points' features in
    registers and keeps no intermediate arrays; F is a constant. Each call allocates its own small
    output, so one evaluator may serve several threads.
    """

    def __init__(self, kernel: GIP, X: np.ndarray, alpha: np.ndarray, n: int):
        J, N = alpha.shape
        self.n, self.J = n, J
        Q, V, A = X[:, :n], X[:, n : 2 * n], X[:, 2 * n :]
        self.alpha = np.ascontiguousarray(alpha, dtype=np.float64)
        self.AT = np.ascontiguousarray(A.T)
        self.VT = np.ascontiguousarray(V.T)
        self.sigma0 = kernel.acc.value("offset").numpy()  # [J]
        self.wa = kernel.acc.value("weights").numpy()  # [J, n]
        self.w1 = kernel.vel.value("w1").numpy()  # [J, n]
        self.w2 = kernel.vel.value("w2").numpy()
        S, Cc = np.zeros((n, N)), np.zeros((n, N))
        W = np.zeros((n, J, 6))
        kinds = []
        for j, factor in enumerate(kernel.pos):
            feats = factor.features(torch.from_numpy(Q[:, j])).numpy()  # the plain path's own features
            revolute = feats.shape[1] == 6
            kinds.append("revolute" if revolute else "prismatic")
            S[j] = feats[:, 0]  # sin q, or q
            if revolute:
                Cc[j] = feats[:, 1]  # cos q
            W[j, :, : feats.shape[1]] = factor.feature_weights().numpy()
        self.S, self.Cc, self.W = S, Cc, W
        self.kinds = tuple(kinds)
        if kernel.friction is not None:
            wf = kernel.friction.value("weights").numpy()  # [J, n]
            self.Fmat = np.ascontiguousarray(wf * (alpha @ V))  # [J, n]
        else:
            self.Fmat = np.zeros((J, n))
        self._pass = compiled_pass(self.kinds)
        self.components(np.zeros(n), np.zeros(n))  # compiles now (first use per joint types), not in a control step

    def components(self, q, v):
        out = np.empty((CHUNKS, self.J, self.n + 2))  # per call: no state shared between calls
        M, n, g = self._pass(q, v, self.W, self.S, self.Cc, self.AT, self.VT, self.alpha, self.w1, self.w2,
                             self.sigma0, self.wa, self.Fmat, out)
        return DynamicsComponents(M=M, n=n, g=g)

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
