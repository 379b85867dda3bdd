"""The Lagrangian Inspired Polynomial (LIP) kernel: GP priors on the kinetic and potential energy,
the torque covariance from the Euler-Lagrange operator (torch, float64, no pydrake).

Giacomuzzo, Carli, Romeres, Dalla Libera, "A Black-Box Physics-Informed Estimator based on
Gaussian Process Regression for Robot Inverse Dynamics Identification", IEEE T-RO 2024. With
``x = (q, q̇, q̈)``, revolute joint ``k`` entering through ``(sin q_k, cos q_k)`` and prismatic joint
``k`` through ``q_k``:

- kinetic energy ``T``, one term per link ``j = 1 … n`` on the joints ``k ≤ j`` (a link's kinetic
  energy depends on the joints before it only):
  ``k_T(x, x') = Σ_j (Σ_{k≤j} a_jk q̇_k q̇'_k)² · Π_{k≤j} p_jk(q_k, q'_k)²``, homogeneous of degree 2
  in ``q̇`` (so ``T(q, 0) = 0``);
- potential energy ``U``: ``k_U(q, q') = Π_k π_k(q_k, q'_k)``, of degree 1 per joint;
- per joint factors ``p = σ_s s s' + σ_c c c' + σ_o`` (revolute; ``s = sin q``, ``c = cos q``) or
  ``p = σ_l q q' + σ_o`` (prismatic), every ``σ`` positive (stored as logs);
- the torque ``τ = d/dt ∂L/∂q̇ − ∂L/∂q`` of ``L = T − U`` is a linear operator ``E`` of the energies,
  so ``cov(τ_a(x), τ_b(x')) = E_a E'_b (k_T + k_U)``; the torque GP is one GP over all joints at
  once (its Gram matrix is ``nN × nN``), not one per joint.

Here the operator is applied in closed form (:func:`torque_covariance`), for any number of joints
of either type; the tests check it against torch's automatic derivatives of the energy kernel.
:func:`energy_covariance` gives ``cov(T(x), τ_b(x'))`` and ``cov(U(q), τ_b(x'))``, from which the
posterior energies (and ``M̂`` from the kinetic energy) follow. Friction, as in the GIP model
(:class:`~gpfl_drake.kernels.ViscousFriction`), is a linear kernel on ``q̇`` added to each joint's
own block: ``Σ_d w_ad q̇_d q̇'_d`` on block ``(a, a)``.

Hyperparameters (:class:`LIPKernel`, all positive, stored as logs, ``n(n+1)/2`` links' pairs):
``kinetic_velocity`` [n(n+1)/2] (the ``a_jk``, pairs ``(j, k ≤ j)`` in order), ``kinetic_position``
[n(n+1)/2, 3], ``potential`` [n, 3] (columns ``σ_s, σ_c, σ_o`` of a revolute joint; ``σ_l, –, σ_o`` of
a prismatic one, whose middle column is unused) and, with friction, ``friction`` [n, n].
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

DTYPE = torch.float64
JOINT_TYPES = ("revolute", "prismatic")


def _pairs(n: int) -> list[tuple[int, int]]:
    """The (link j, joint k ≤ j) pairs in the order of the kinetic hyperparameters."""
    return [(j, k) for j in range(n) for k in range(j + 1)]


def _factor(q1, q2, theta, prismatic: bool, squared: bool):
    """``(f, ∂f/∂q, ∂f/∂q', ∂²f/∂q∂q')`` of one joint's factor on ``q1 [N1, 1]``, ``q2 [1, N2]``;
    ``theta [3]`` positive; ``f = p²`` when ``squared``."""
    if prismatic:
        l, o = theta[0], theta[2]
        p = l * q1 * q2 + o
        dp, dpp = (l * q2).expand_as(p), (l * q1).expand_as(p)
        ddp = l.expand_as(p)
    else:
        sa, ca, o = theta[0], theta[1], theta[2]
        s1, c1, s2, c2 = torch.sin(q1), torch.cos(q1), torch.sin(q2), torch.cos(q2)
        p = sa * s1 * s2 + ca * c1 * c2 + o
        dp = sa * c1 * s2 - ca * s1 * c2
        dpp = sa * s1 * c2 - ca * c1 * s2
        ddp = sa * c1 * c2 + ca * s1 * s2
    if not squared:
        return p, dp, dpp, ddp
    return p * p, 2 * p * dp, 2 * p * dpp, 2 * (dp * dpp + p * ddp)


def _exclusive_products(F):
    """``(Π_{k≠a} F_k [..., m], Π_{k≠a,b} F_k [..., m, m])`` of the last axis, from prefix and suffix
    products (no division: a factor may be 0; the second is 1 on its diagonal, which is not used)."""
    m = F.shape[-1]
    ones = F.new_ones(F.shape[:-1] + (1,))
    prefix = torch.cat([ones, torch.cumprod(F, -1)], -1)  # prefix[a] = Π_{k<a}
    suffix = torch.cat([torch.flip(torch.cumprod(torch.flip(F, (-1,)), -1), (-1,)), ones], -1)  # suffix[a] = Π_{k≥a}
    others = prefix[..., :m] * suffix[..., 1:]
    rows = []
    for a in range(m):  # Π_{k≠a,b} = prefix[a] · Π_{a<k<b} · suffix[b+1] for b > a; symmetric
        between = torch.cat([ones, torch.cumprod(F[..., a + 1 : m - 1], -1)], -1) if a + 1 < m else F.new_zeros(F.shape[:-1] + (0,))
        upper = prefix[..., a : a + 1] * between * suffix[..., a + 2 :]
        rows.append(torch.cat([F.new_ones(F.shape[:-1] + (a + 1,)), upper], -1))
    upper = torch.stack(rows, -2)  # [..., a, b], filled for b > a
    return others, torch.triu(upper, 1) + torch.triu(upper, 1).transpose(-1, -2) + torch.eye(m, dtype=F.dtype)


def _product_derivatives(F, dF, dFp, ddF):
    """For ``P = Π_k F_k`` (the last axis, ``m`` factors): ``P``, ``P_a = ∂P/∂q_a``, ``P'_b = ∂P/∂q'_b``
    and ``P_ab' = ∂²P/∂q_a∂q'_b`` ([..., m, m]), without dividing by any factor (a factor may be 0)."""
    m = F.shape[-1]
    eye = torch.eye(m, dtype=torch.bool)
    others, others2 = _exclusive_products(F)
    Pab = torch.where(eye, (others * ddF)[..., :, None], others2 * dF[..., :, None] * dFp[..., None, :])
    return F.prod(-1), others * dF, others * dFp, Pab


class LIPKernel:
    """The LIP kernel of a robot with ``joint_types`` (see the module docstring).

    Parameters
    ----------
    joint_types : sequence of {"revolute", "prismatic"}
    friction : bool
        Add the linear friction kernel on ``q̇`` to each joint's own block.
    """

    def __init__(self, joint_types: Sequence[str], friction: bool = True):
        types = tuple(joint_types)
        for i, kind in enumerate(types):
            if kind not in JOINT_TYPES:
                raise ValueError(f"joint {i}: unknown joint type {kind!r} ({' or '.join(JOINT_TYPES)})")
        if not types:
            raise ValueError("a LIP kernel needs at least one joint")
        if not isinstance(friction, bool):
            raise TypeError(f"friction must be a bool, got {friction!r}")
        self.joint_types = types
        self.num_joints = n = len(types)
        self.friction = friction
        P = n * (n + 1) // 2
        self.raw = {"kinetic_velocity": torch.zeros(P, dtype=DTYPE), "kinetic_position": torch.zeros(P, 3, dtype=DTYPE),
                    "potential": torch.zeros(n, 3, dtype=DTYPE)}
        if friction:
            self.raw["friction"] = torch.zeros(n, n, dtype=DTYPE)

    # -- hyperparameters -----------------------------------------------------------------------
    def named_parameters(self) -> dict[str, torch.Tensor]:
        """The raw (log) hyperparameters by name."""
        return dict(self.raw)

    def load_parameters(self, params: dict) -> None:
        """Set raw hyperparameters by name (arrays or tensors of the stored shapes)."""
        for name, value in params.items():
            if name not in self.raw:
                raise KeyError(f"unknown LIP hyperparameter {name!r}; the kernel has {sorted(self.raw)}")
            value = torch.as_tensor(np.asarray(value, dtype=float) if not isinstance(value, torch.Tensor) else value, dtype=DTYPE)
            if value.shape != self.raw[name].shape:
                raise ValueError(f"LIP hyperparameter {name!r} has shape {tuple(value.shape)}, expected {tuple(self.raw[name].shape)}")
            self.raw[name] = value.clone()

    def requires_grad_(self, flag: bool = True) -> "LIPKernel":
        for value in self.raw.values():
            value.requires_grad_(flag)
        return self

    def detach_(self) -> "LIPKernel":
        self.raw = {k: v.detach() for k, v in self.raw.items()}
        return self

    def spec(self) -> dict:
        return {"type": "LIP", "joint_types": list(self.joint_types), "friction": self.friction}

    @classmethod
    def from_spec(cls, spec: dict) -> "LIPKernel":
        if not (isinstance(spec, dict) and spec.get("type") == "LIP"):
            raise ValueError(f"not a LIP kernel spec: {spec!r}")
        if not isinstance(spec.get("joint_types"), list):
            raise ValueError(f"LIP kernel spec: joint_types must be a list, got {spec.get('joint_types')!r}")
        return cls(spec["joint_types"], friction=spec.get("friction", True))

    def _positive(self):
        return {k: torch.exp(v) for k, v in self.raw.items()}

    # -- covariances ---------------------------------------------------------------------------
    def _split(self, X):
        X = torch.as_tensor(X, dtype=DTYPE)
        n = self.num_joints
        if X.ndim != 2 or X.shape[1] != 3 * n:
            raise ValueError(f"LIP inputs must be [q, q̇, q̈] with {3 * n} columns, got shape {tuple(X.shape)}")
        return X[:, :n], X[:, n : 2 * n], X[:, 2 * n :]

    def _link_terms(self, q1, q2, sigma):
        """Per link: (a [n], P, P_a [N1,N2,n], P'_b [N1,N2,n], P_ab' [N1,N2,n,n]) of its position product."""
        n, pad = self.num_joints, torch.nn.functional.pad
        pairs = _pairs(n)
        index = 0
        for j in range(n):
            m = j + 1
            a = torch.cat([sigma["kinetic_velocity"][index : index + m], q1.new_zeros(n - m)])
            parts = [_factor(q1[:, k : k + 1], q2[None, :, k], sigma["kinetic_position"][index + k], self.joint_types[k] == "prismatic", True)
                     for k in range(m)]
            assert pairs[index] == (j, 0)
            index += m
            P, Pa, Pb, Pab = _product_derivatives(*(torch.stack([f[i] for f in parts], -1) for i in range(4)))
            yield a, P, pad(Pa, (0, n - m)), pad(Pb, (0, n - m)), pad(Pab, (0, n - m, 0, n - m))

    def torque_covariance(self, X1, X2) -> torch.Tensor:
        """``cov(τ_a(x1_i), τ_b(x2_k))`` [N1, N2, n, n], friction included (no noise)."""
        q1, dq1, ddq1 = self._split(X1)
        q2, dq2, ddq2 = self._split(X2)
        n = self.num_joints
        sigma = self._positive()
        pot = [_factor(q1[:, k : k + 1], q2[None, :, k], sigma["potential"][k], self.joint_types[k] == "prismatic", False) for k in range(n)]
        out = _product_derivatives(*(torch.stack([f[i] for f in pot], -1) for i in range(4)))[3]  # ∂²k_U/∂q_a∂q'_b

        def dot(A, B):
            return (A * B).sum(-1)

        def S(t):  # a scalar per pair, against the [n, n] blocks
            return t[..., None, None]

        for a, P, Pa, Pb, Pab in self._link_terms(q1, q2, sigma):
            v, r = (a * dq1)[:, None, :], (a * ddq1)[:, None, :]  # from x1: A q̇, A q̈
            w, wt = (a * dq2)[None], (a * ddq2)[None]  # from x2
            u, ut = dot(v, dq2[None]), dot(v, ddq2[None])  # q̇ᵀA q̇', q̇ᵀA q̈'
            s, st = dot(r, dq2[None]), dot(r, ddq2[None])  # q̈ᵀA q̇', q̈ᵀA q̈'
            D, Dp = dot(Pa, dq1[:, None]), dot(Pb, dq2[None])  # dP/dt along x1, along x2
            E = (Pab * dq2[None, :, None, :]).sum(-1)  # Σ_c P_ac' q̇'_c
            Q = (Pab * dq1[:, None, :, None]).sum(-2)  # Σ_c q̇_c P_cb'
            H = dot(Q, dq2[None])
            out = (out + 2 * torch.diag(a) * S(ut * D + u * H + Dp * s + P * st)
                   + 2 * wt[..., :, None] * (v[..., None, :] * S(D) + S(P) * r[..., None, :])
                   + 2 * w[..., :, None] * (v[..., None, :] * S(H) + S(Dp) * r[..., None, :])
                   - 2 * S(ut) * v[..., None, :] * Pa[..., :, None]
                   - 2 * S(u) * v[..., None, :] * E[..., :, None]
                   - 2 * w[..., :, None] * (S(u) * Q[..., None, :] + Pb[..., None, :] * S(s))
                   + S(u * u) * Pab)
        if self.friction:
            F = (dq1[:, None, None, :] * dq2[None, :, None, :] * sigma["friction"]).sum(-1)  # [N1, N2, n]: block (a, a)
            out = out + torch.diag_embed(F)
        return out

    def energy_covariance(self, X1, X2) -> tuple[torch.Tensor, torch.Tensor]:
        """``(cov(T(x1_i), τ_b(x2_k)), cov(U(q1_i), τ_b(x2_k)))``, [N1, N2, n] each (the energies at
        the points ``X1``, whose ``q̈`` columns are not used; friction does not enter)."""
        q1, dq1, _ = self._split(X1)
        q2, dq2, ddq2 = self._split(X2)
        n = self.num_joints
        sigma = self._positive()
        pot = [_factor(q1[:, k : k + 1], q2[None, :, k], sigma["potential"][k], self.joint_types[k] == "prismatic", False) for k in range(n)]
        U = _product_derivatives(*(torch.stack([f[i] for f in pot], -1) for i in range(4)))[2]  # ∂k_U/∂q'_b
        T = torch.zeros_like(U)
        for a, P, Pa, Pb, Pab in self._link_terms(q1, q2, sigma):
            v = (a * dq1)[:, None, :]
            u, ut = (v * dq2[None]).sum(-1), (v * ddq2[None]).sum(-1)
            Dp = (Pb * dq2[None]).sum(-1)
            T = T + 2 * v * (ut * P + u * Dp)[..., None] - (u * u)[..., None] * Pb
        return T, U

    def gram(self, X) -> torch.Tensor:
        """The ``nN × nN`` torque covariance of the points ``X``, outputs joint-major (rows ``a·N … (a+1)N − 1``
        are joint ``a``'s)."""
        K = self.torque_covariance(X, X)
        N, n = K.shape[0], self.num_joints
        return K.permute(2, 0, 3, 1).reshape(n * N, n * N)
