"""The compiled pass of the LIP posterior mean: ``τ̂(x*) = Σ_i Σ_b K_ab(x*, x_i) α_ib`` at one point
(numba; :mod:`gpfl_drake.lip` has the kernel and the closed form this contracts).

Per training point and link ``j`` (its ``m = j + 1`` joints) the position product ``P = Π_k f_k``
enters through ``P``, ``∂P/∂q*_a``, ``∂P/∂q_ib`` and the contractions ``Σ_b ∂²P/∂q*_a∂q_ib c_b``
with ``c = α_i`` and ``c = q̇_i``: each is an exclusive product or an exclusive directional
derivative, from prefix and suffix products in ``O(m)`` (no division: a factor may be 0). The
kinetic blocks' contraction with ``α_i`` then takes ``O(m)``; the potential's likewise over all
joints. Friction is a constant matrix times ``q̇*``, added by the caller.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=False, fastmath=False, nogil=True)
def _exclusive(f, c1, c2, m, excl_p, excl_d1, excl_d2, pre_p, pre_d1, pre_d2, suf_p, suf_d1, suf_d2):
    """``excl_p[a] = Π_{k≠a} f_k`` and ``excl_dX[a] = Σ_{b≠a} cX_b Π_{k≠a,b} f_k`` for ``a < m``."""
    pre_p[0], pre_d1[0], pre_d2[0] = 1.0, 0.0, 0.0
    for k in range(m):
        pre_p[k + 1] = pre_p[k] * f[k]
        pre_d1[k + 1] = pre_d1[k] * f[k] + pre_p[k] * c1[k]
        pre_d2[k + 1] = pre_d2[k] * f[k] + pre_p[k] * c2[k]
    suf_p[m], suf_d1[m], suf_d2[m] = 1.0, 0.0, 0.0
    for k in range(m - 1, -1, -1):
        suf_p[k] = f[k] * suf_p[k + 1]
        suf_d1[k] = f[k] * suf_d1[k + 1] + c1[k] * suf_p[k + 1]
        suf_d2[k] = f[k] * suf_d2[k + 1] + c2[k] * suf_p[k + 1]
    for a in range(m):
        excl_p[a] = pre_p[a] * suf_p[a + 1]
        excl_d1[a] = pre_d1[a] * suf_p[a + 1] + pre_p[a] * suf_d1[a + 1]
        excl_d2[a] = pre_d2[a] * suf_p[a + 1] + pre_p[a] * suf_d2[a + 1]


@numba.njit(cache=False, fastmath=False, nogil=True)
def lip_torque(q, dq, ddq, prismatic, S, C, Qd, Qdd, A, a_flat, kpos, pot, out):
    """Add ``Σ_i Σ_b K_ab(x*, x_i) α_ib`` (kinetic and potential, no friction) to ``out`` [n].

    ``q, dq, ddq`` [n]: the point; ``prismatic`` [n] bool; the training points' ``S, C`` [N, n]
    (``sin q, cos q``; a prismatic joint's ``q`` in ``S``), ``Qd, Qdd`` [N, n] (``q̇, q̈``), ``A`` [N, n]
    (``α``); positive hyperparameters ``a_flat`` [P], ``kpos`` [P, 3], ``pot`` [n, 3].
    """
    N, n = S.shape
    s0 = np.empty(n)
    c0 = np.empty(n)
    for k in range(n):
        if prismatic[k]:
            s0[k], c0[k] = q[k], 0.0
        else:
            s0[k], c0[k] = np.sin(q[k]), np.cos(q[k])
    f = np.empty(n)
    df = np.empty(n)
    dfp = np.empty(n)
    ddf = np.empty(n)
    c1 = np.empty(n)
    c2 = np.empty(n)
    excl_p = np.empty(n)
    excl_d1 = np.empty(n)
    excl_d2 = np.empty(n)
    pre_p = np.empty(n + 1)
    pre_d1 = np.empty(n + 1)
    pre_d2 = np.empty(n + 1)
    suf_p = np.empty(n + 1)
    suf_d1 = np.empty(n + 1)
    suf_d2 = np.empty(n + 1)
    for i in range(N):
        # the potential: P_U = Π_k π_k over all joints, degree 1
        for k in range(n):
            si, ci = S[i, k], C[i, k]
            if prismatic[k]:
                l, o = pot[k, 0], pot[k, 2]
                f[k] = l * s0[k] * si + o
                df[k] = l * si
                dfp[k] = l * s0[k]
                ddf[k] = l
            else:
                sa, ca, o = pot[k, 0], pot[k, 1], pot[k, 2]
                f[k] = sa * s0[k] * si + ca * c0[k] * ci + o
                df[k] = sa * c0[k] * si - ca * s0[k] * ci
                dfp[k] = sa * s0[k] * ci - ca * c0[k] * si
                ddf[k] = sa * c0[k] * ci + ca * s0[k] * si
            c1[k] = dfp[k] * A[i, k]
            c2[k] = 0.0
        _exclusive(f, c1, c2, n, excl_p, excl_d1, excl_d2, pre_p, pre_d1, pre_d2, suf_p, suf_d1, suf_d2)
        for a in range(n):
            out[a] += df[a] * excl_d1[a] + excl_p[a] * ddf[a] * A[i, a]
        # the kinetic energy, link by link
        offset = 0
        for j in range(n):
            m = j + 1
            for k in range(m):
                si, ci = S[i, k], C[i, k]
                if prismatic[k]:
                    l, o = kpos[offset + k, 0], kpos[offset + k, 2]
                    p = l * s0[k] * si + o
                    dp = l * si
                    dpp = l * s0[k]
                    ddp = l
                else:
                    sa, ca, o = kpos[offset + k, 0], kpos[offset + k, 1], kpos[offset + k, 2]
                    p = sa * s0[k] * si + ca * c0[k] * ci + o
                    dp = sa * c0[k] * si - ca * s0[k] * ci
                    dpp = sa * s0[k] * ci - ca * c0[k] * si
                    ddp = sa * c0[k] * ci + ca * s0[k] * si
                f[k] = p * p
                df[k] = 2.0 * p * dp
                dfp[k] = 2.0 * p * dpp
                ddf[k] = 2.0 * (dp * dpp + p * ddp)
                c1[k] = dfp[k] * A[i, k]
                c2[k] = dfp[k] * Qd[i, k]
            _exclusive(f, c1, c2, m, excl_p, excl_d1, excl_d2, pre_p, pre_d1, pre_d2, suf_p, suf_d1, suf_d2)
            P = pre_p[m]
            u = 0.0
            ut = 0.0
            s = 0.0
            st = 0.0
            D = 0.0
            Dp = 0.0
            H = 0.0
            va = 0.0
            ra = 0.0
            Qa = 0.0
            Pb_alpha = 0.0
            for k in range(m):
                ak = a_flat[offset + k]
                v, r = ak * dq[k], ak * ddq[k]
                u += v * Qd[i, k]
                ut += v * Qdd[i, k]
                s += r * Qd[i, k]
                st += r * Qdd[i, k]
                va += v * A[i, k]
                ra += r * A[i, k]
                D += excl_p[k] * df[k] * dq[k]
                Dp += excl_p[k] * dfp[k] * Qd[i, k]
                Pb_alpha += excl_p[k] * dfp[k] * A[i, k]
                G = df[k] * excl_d1[k] + excl_p[k] * ddf[k] * A[i, k]  # (P_qq' α)_k
                E = df[k] * excl_d2[k] + excl_p[k] * ddf[k] * Qd[i, k]  # (P_qq' q̇_i)_k
                Qa += dq[k] * G
                H += dq[k] * E
                c1[k] = G  # kept for the output loop
                c2[k] = E
            diag = ut * D + u * H + Dp * s + P * st
            for k in range(m):
                ak = a_flat[offset + k]
                w, wt = ak * Qd[i, k], ak * Qdd[i, k]
                Pk = excl_p[k] * df[k]
                out[k] += (2.0 * ak * A[i, k] * diag + 2.0 * wt * (D * va + P * ra) + 2.0 * w * (H * va + Dp * ra)
                           - 2.0 * ut * va * Pk - 2.0 * u * va * c2[k] - 2.0 * w * (u * Qa + s * Pb_alpha) + u * u * c1[k])
            offset += m
