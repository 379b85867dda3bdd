"""The compiled pass of the LIP posterior mean: ``τ̂(x*) = Σ_i Σ_b K_ab(x*, x_i) α_ib`` at one point
(numba; :mod:`gpfl_drake.lip` has the kernel and the closed form this contracts).

Per training point and link ``j`` (its ``m = j + 1`` joints) the position product ``P = Π_k f_k``
enters through ``P``, ``∂P/∂q*_a``, ``∂P/∂q_ib`` and the contractions ``Σ_b ∂²P/∂q*_a∂q_ib c_b``
with ``c = α_i`` and ``c = q̇_i``: each is an exclusive product or an exclusive directional
derivative, from prefix and suffix products in ``O(m)`` (no division: a factor may be 0). The
kinetic blocks' contraction with ``α_i`` then takes ``O(m)``; the potential's likewise over all
joints. Friction is a constant matrix times ``q̇*``, added by the caller. The loops run over blocks
of training points (the arrays by joint), so that they vectorise; the sums over a block are
reassociated, a round-off-level change.
"""

from __future__ import annotations

import numba
import numpy as np

#: numba's fast-math flags of the pass: reassociation and fused multiply-adds only (no assumptions
#: about NaN or infinities), so that the sums over a block's points vectorise.
FASTMATH = {"reassoc", "contract"}
#: Training points per block: the inner loops run over a block's points.
BLOCK = 64


@numba.njit(fastmath=FASTMATH, nogil=True, inline="always")
def _factors(s0, c0, prismatic, S, C, i0, B, theta, k, squared, f, df, dfp, ddf):
    """Row ``k`` of ``f, ∂f/∂q*, ∂f/∂q_i, ∂²f/∂q*∂q_i`` over the block's points: joint ``k``'s factor
    ``p`` (``f = p²`` when ``squared``)."""
    for b in range(B):
        si = S[k, i0 + b]
        if prismatic:
            l = theta[0]
            p = l * s0 * si + theta[2]
            dp = l * si
            dpp = l * s0
            ddp = l
        else:
            sa, ca = theta[0], theta[1]
            ci = C[k, i0 + b]
            p = sa * s0 * si + ca * c0 * ci + theta[2]
            dp = sa * c0 * si - ca * s0 * ci
            dpp = sa * s0 * ci - ca * c0 * si
            ddp = sa * c0 * ci + ca * s0 * si
        if squared:
            f[k, b] = p * p
            df[k, b] = 2.0 * p * dp
            dfp[k, b] = 2.0 * p * dpp
            ddf[k, b] = 2.0 * (dp * dpp + p * ddp)
        else:
            f[k, b] = p
            df[k, b] = dp
            dfp[k, b] = dpp
            ddf[k, b] = ddp


@numba.njit(fastmath=FASTMATH, nogil=True, inline="always")
def _exclusive(f, c1, c2, m, B, pre_p, pre_d1, pre_d2, suf_p, suf_d1, suf_d2):
    """Prefix and suffix products of the rows ``k < m`` of ``f`` and their directional derivatives
    along ``c1``, ``c2``: ``Π_{k≠a} f_k = pre_p[a] suf_p[a+1]``, ``Σ_{b≠a} c_b Π_{k≠a,b} f_k =
    pre_d[a] suf_p[a+1] + pre_p[a] suf_d[a+1]``."""
    for b in range(B):
        pre_p[0, b] = 1.0
        pre_d1[0, b] = 0.0
        pre_d2[0, b] = 0.0
        suf_p[m, b] = 1.0
        suf_d1[m, b] = 0.0
        suf_d2[m, b] = 0.0
    for k in range(m):
        for b in range(B):
            pre_p[k + 1, b] = pre_p[k, b] * f[k, b]
            pre_d1[k + 1, b] = pre_d1[k, b] * f[k, b] + pre_p[k, b] * c1[k, b]
            pre_d2[k + 1, b] = pre_d2[k, b] * f[k, b] + pre_p[k, b] * c2[k, b]
    for k in range(m - 1, -1, -1):
        for b in range(B):
            suf_p[k, b] = f[k, b] * suf_p[k + 1, b]
            suf_d1[k, b] = f[k, b] * suf_d1[k + 1, b] + c1[k, b] * suf_p[k + 1, b]
            suf_d2[k, b] = f[k, b] * suf_d2[k + 1, b] + c2[k, b] * suf_p[k + 1, b]


@numba.njit(fastmath=FASTMATH, nogil=True)
def lip_torque(q, dq, ddq, prismatic, S, C, Qd, Qdd, A, a_flat, kpos, pot, out):
    """Add ``Σ_i Σ_b K_ab(x*, x_i) α_ib`` (kinetic and potential, no friction) to ``out`` [n].

    ``q, dq, ddq`` [n]: the point; ``prismatic`` [n] bool; the training points by joint: ``S, C``
    [n, N] (``sin q, cos q``; a prismatic joint's ``q`` in ``S``), ``Qd, Qdd`` [n, N] (``q̇, q̈``),
    ``A`` [n, N] (``α``); positive hyperparameters ``a_flat`` [P], ``kpos`` [P, 3], ``pot`` [n, 3].
    ``acc`` rows: u, ũ, s, s̃, vᵀα, rᵀα, D, D', P'ᵀα, q̇*ᵀ(P_qq'α), H and the diagonal term.
    """
    n, N = S.shape
    s0 = np.empty(n); c0 = np.empty(n)
    for k in range(n):
        if prismatic[k]:
            s0[k] = q[k]; c0[k] = 0.0
        else:
            s0[k] = np.sin(q[k]); c0[k] = np.cos(q[k])
    f = np.empty((n, BLOCK)); df = np.empty((n, BLOCK)); dfp = np.empty((n, BLOCK)); ddf = np.empty((n, BLOCK))
    c1 = np.zeros((n, BLOCK)); c2 = np.zeros((n, BLOCK))
    pre_p = np.empty((n + 1, BLOCK)); pre_d1 = np.empty((n + 1, BLOCK)); pre_d2 = np.empty((n + 1, BLOCK))
    suf_p = np.empty((n + 1, BLOCK)); suf_d1 = np.empty((n + 1, BLOCK)); suf_d2 = np.empty((n + 1, BLOCK))
    G = np.empty((n, BLOCK)); E = np.empty((n, BLOCK))
    acc = np.empty((12, BLOCK))
    for i0 in range(0, N, BLOCK):
        B = min(BLOCK, N - i0)
        for k in range(n):
            _factors(s0[k], c0[k], prismatic[k], S, C, i0, B, pot[k], k, False, f, df, dfp, ddf)
            for b in range(B):
                c1[k, b] = dfp[k, b] * A[k, i0 + b]
                c2[k, b] = 0.0
        _exclusive(f, c1, c2, n, B, pre_p, pre_d1, pre_d2, suf_p, suf_d1, suf_d2)
        for a in range(n):
            total = 0.0
            for b in range(B):
                total += (df[a, b] * (pre_d1[a, b] * suf_p[a + 1, b] + pre_p[a, b] * suf_d1[a + 1, b])
                          + pre_p[a, b] * suf_p[a + 1, b] * ddf[a, b] * A[a, i0 + b])
            out[a] += total
        offset = 0
        for j in range(n):
            m = j + 1
            for k in range(m):
                _factors(s0[k], c0[k], prismatic[k], S, C, i0, B, kpos[offset + k], k, True, f, df, dfp, ddf)
                for b in range(B):
                    c1[k, b] = dfp[k, b] * A[k, i0 + b]
                    c2[k, b] = dfp[k, b] * Qd[k, i0 + b]
            _exclusive(f, c1, c2, m, B, pre_p, pre_d1, pre_d2, suf_p, suf_d1, suf_d2)
            for r in range(11):
                for b in range(B):
                    acc[r, b] = 0.0
            for k in range(m):
                ak = a_flat[offset + k]
                v = ak * dq[k]; rr = ak * ddq[k]; dqk = dq[k]
                for b in range(B):
                    i = i0 + b
                    ex = pre_p[k, b] * suf_p[k + 1, b]
                    qd = Qd[k, i]; qdd = Qdd[k, i]; al = A[k, i]
                    acc[0, b] += v * qd
                    acc[1, b] += v * qdd
                    acc[2, b] += rr * qd
                    acc[3, b] += rr * qdd
                    acc[4, b] += v * al
                    acc[5, b] += rr * al
                    acc[6, b] += ex * df[k, b] * dqk
                    acc[7, b] += ex * dfp[k, b] * qd
                    acc[8, b] += ex * dfp[k, b] * al
                    g = df[k, b] * (pre_d1[k, b] * suf_p[k + 1, b] + pre_p[k, b] * suf_d1[k + 1, b]) + ex * ddf[k, b] * al
                    e = df[k, b] * (pre_d2[k, b] * suf_p[k + 1, b] + pre_p[k, b] * suf_d2[k + 1, b]) + ex * ddf[k, b] * qd
                    G[k, b] = g
                    E[k, b] = e
                    acc[9, b] += dqk * g
                    acc[10, b] += dqk * e
            for b in range(B):
                acc[11, b] = acc[1, b] * acc[6, b] + acc[0, b] * acc[10, b] + acc[7, b] * acc[2, b] + pre_p[m, b] * acc[3, b]
            for k in range(m):
                ak = a_flat[offset + k]
                total = 0.0
                for b in range(B):
                    i = i0 + b
                    u = acc[0, b]; ut = acc[1, b]; s = acc[2, b]; va = acc[4, b]; ra = acc[5, b]
                    D = acc[6, b]; Dp = acc[7, b]; Pba = acc[8, b]; Qa = acc[9, b]; H = acc[10, b]
                    w = ak * Qd[k, i]; wt = ak * Qdd[k, i]
                    P = pre_p[m, b]
                    Pk = pre_p[k, b] * suf_p[k + 1, b] * df[k, b]
                    total += (2.0 * ak * A[k, i] * acc[11, b] + 2.0 * wt * (D * va + P * ra) + 2.0 * w * (H * va + Dp * ra)
                              - 2.0 * ut * va * Pk - 2.0 * u * va * E[k, b] - 2.0 * w * (u * Qa + s * Pba) + u * u * G[k, b])
                out[k] += total
            offset += m
