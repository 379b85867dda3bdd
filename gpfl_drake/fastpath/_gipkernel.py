"""The GIP posterior-mean pass as one compiled loop (numba), specialised to the joint types.

For output ``j`` and training point ``k`` the pass forms

    P_jk = α_jk Π_i φ(q_i)ᵀ diag(W_ij) φ(Q_ki)

with the position features of the training point generated in registers from ``sin Q_ki`` and
``cos Q_ki`` (revolute: ``[s, c, 1, s², s c, c²]``) or from ``Q_ki`` (prismatic: ``[x, 1, x²]``),
as :meth:`~gpfl_drake.kernels.RevoluteFactor.features` forms them (a revolute factor with
``c² = 1 − s²`` folded into its weights: four FMAs), and accumulates

    acc[j, d]     = Σ_k P_jk A_kd          (d < n; M̂ before the weights ``wa``)
    acc[j, n]     = Σ_k P_jk               (ĝ before the offset ``σ0``)
    acc[j, n + 1] = Σ_k P_jk ((w1_j∘q̇)·V_k)((w2_j∘q̇)·V_k)    (the velocity part of n̂)

in one pass over the training points, in blocks of :data:`BLOCK`: every output's work runs over one
block while its inputs are in L2, and its sums are added into ``acc`` (the per-output coefficients
of the query, ``W ∘ φ(q)`` and ``w∘q̇``, formed once per pass). An output's work on a block is a
few short loops (:data:`SPLIT`): one per joint factor, multiplying ``P`` in a block-sized buffer
(in L1), one for the velocity term, one for the sums; the only intermediate arrays are those two
buffers. The loop bodies are generated as source text for the joint types (every sum over joints
written out), so LLVM vectorises them over training points; a Python loop or a runtime-length
inner loop would not vectorise.

The training points are split into ``CHUNKS`` fixed halves summed in a fixed order, with two
wrappers over one noinline span (:mod:`gpfl_drake.fastpath._codegen`): on the calling thread or on
two of numba's threads, the same bits either way. The span uses 512-bit vectors where the CPU has
them.

Compilation happens when the first evaluator for a joint-type signature is built (tens of seconds;
benchmarks/README.md); the generated module is a file in the kernel cache
(:mod:`gpfl_drake.fastpath._kernelcache`), so numba keeps its machine code and later processes load it.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from gpfl_drake.fastpath import _kernelcache
from gpfl_drake.fastpath._codegen import CHUNKS, NOINLINE_SOURCE, THREADS, VECTORS_512_SOURCE, check_threads, chunked

#: Outputs per loop over the training points. One: its nine running sums and the factor
#: coefficients fit sixteen 256-bit registers, where two outputs per loop spill them (an AMD EPYC
#: without AVX-512, same-process A/B, one thread: one output per loop 0.81 of two, both blocked;
#: on an AVX-512 Xeon, with 32 registers, one and two were within the noise: benchmarks/README.md).
GROUP = 1

#: Training points per block: every output's loop runs over one block (its 28 input rows and α:
#: 280 bytes a point, 140 KB for 512, inside L2) before the next block is read, instead of each
#: output re-reading all N points from L3 (one output per loop: 0.79-0.80 of the same without
#: blocks, benchmarks/README.md). None: each output group over all points in turn.
BLOCK = 512

#: Each output's work on a block in short loops instead of one: one loop per joint factor (its
#: few coefficients stay in registers; the running product ``P`` in a block-sized buffer, in L1),
#: one for the velocity term, one for the sums. The fused loop holds nine running sums and some
#: fifty coefficients at once, more than sixteen 256-bit registers: LLVM keeps the coefficients on
#: the stack and reloads them for every vector (an AMD EPYC, same-process A/B: 0.78-0.91 of the
#: fused loop; benchmarks/README.md). False: the fused loop, ``group`` outputs each.
SPLIT = True


def kernel_source(kinds: tuple[str, ...], group: int = GROUP, block: int | None = BLOCK, split: bool = SPLIT) -> str:
    """Source text of ``span(...)`` for joints of the given kinds (``"revolute"``/``"prismatic"``):
    ``group`` outputs per loop over the training points, all outputs over each ``block`` points
    (None: all outputs over the whole span, one group after another); ``split``: each output's
    work on a block as :data:`SPLIT` says (one output per loop only)."""
    n = len(kinds)
    if split and group != 1:
        raise ValueError(f"the split loops serve one output per loop; got group={group}")
    lines = ["def span(kc, pr, S, Cc, A, V, alpha, lo, hi, acc):", "    noinline()", "    vectors_512()", "    J = alpha.shape[0]"]
    w = lines.append
    w("    for j in range(J):")
    w(f"        for d in range({n + 2}):")
    w("            acc[j, d] = 0.0")

    def factor(g, i, kind):
        if kind == "revolute":
            return f"(m{g}_{i}_a + s{i} * (k{g}_{i}_0 + m{g}_{i}_b * s{i} + k{g}_{i}_4 * c{i}) + k{g}_{i}_1 * c{i})"
        return f"(k{g}_{i}_1 + s{i} * (k{g}_{i}_0 + k{g}_{i}_2 * s{i}))"

    def load_output(g, row, p):  # output ``row``'s coefficients into the names factor() and the velocity sums read
        for i, kind in enumerate(kinds):
            names = [f"m{g}_{i}_a", f"k{g}_{i}_0", f"m{g}_{i}_b", f"k{g}_{i}_4", f"k{g}_{i}_1"] if kind == "revolute" else \
                [f"k{g}_{i}_1", f"k{g}_{i}_0", f"k{g}_{i}_2"]
            w(p + "; ".join(f"{x} = kc[{row}, {i}, {f}]" for f, x in enumerate(names)))
        w(p + "; ".join(f"p{g}_{d} = pr[{row}, 0, {d}]; r{g}_{d} = pr[{row}, 1, {d}]" for d in range(n)))
        w(p + f"al{g} = alpha[{row}, b0:b1]")

    def emit_split(pad):  # output j0 over the points b0 .. b1 − 1, one short loop per joint factor (SPLIT)
        p, q = " " * pad, " " * (pad + 4)
        load_output(0, "j0", p)
        for i, kind in enumerate(kinds):
            w(p + "for k in range(b1 - b0):")
            w(q + f"s{i} = S{i}[k]" + (f"; c{i} = C{i}[k]" if kind == "revolute" else ""))
            w(q + (f"Pb[k] = al0[k] * {factor(0, i, kind)}" if i == 0 else f"Pb[k] *= {factor(0, i, kind)}"))
        w(p + "for k in range(b1 - b0):")
        w(q + "; ".join(f"x{d} = V{d}[k]" for d in range(n)))
        w(q + "Qb[k] = Pb[k] * (" + " + ".join(f"p0_{d} * x{d}" for d in range(n)) + ") * (" + " + ".join(f"r0_{d} * x{d}" for d in range(n)) + ")")
        w(p + "; ".join(f"t0_{d} = 0.0" for d in range(n + 2)))
        w(p + "for k in range(b1 - b0):")
        w(q + "P0 = Pb[k]; " + "; ".join(f"t0_{d} += P0 * A{d}[k]" for d in range(n)) + f"; t0_{n} += P0; t0_{n + 1} += Qb[k]")
        w(p + "; ".join(f"acc[j0, {d}] += t0_{d}" for d in range(n + 2)))

    def emit(G, pad):  # outputs j0 .. j0 + G − 1 in one loop over the points b0 .. b1 − 1
        p = " " * pad
        for g in range(G):
            load_output(g, f"j0 + {g}", p)
            w(p + "; ".join(f"t{g}_{d} = 0.0" for d in range(n + 2)))
        w(p + "for k in range(b1 - b0):")
        q = p + "    "
        for i, kind in enumerate(kinds):
            w(q + f"s{i} = S{i}[k]" + (f"; c{i} = C{i}[k]" if kind == "revolute" else ""))
        w(q + "; ".join(f"a{d} = A{d}[k]; x{d} = V{d}[k]" for d in range(n)))
        for g in range(G):
            for i, kind in enumerate(kinds):
                w(q + (f"P{g} = al{g}[k] * {factor(g, i, kind)}" if i == 0 else f"P{g} *= {factor(g, i, kind)}"))
            for d in range(n):
                w(q + f"t{g}_{d} += P{g} * a{d}")
            w(q + f"t{g}_{n} += P{g}")
            w(q + "u1 = " + " + ".join(f"p{g}_{d} * x{d}" for d in range(n)))
            w(q + "u2 = " + " + ".join(f"r{g}_{d} * x{d}" for d in range(n)))
            w(q + f"t{g}_{n + 1} += P{g} * u1 * u2")
        for g in range(G):
            w(p + "; ".join(f"acc[j0 + {g}, {d}] += t{g}_{d}" for d in range(n + 2)))

    size = "hi - lo" if block is None else str(int(block))
    if split:  # the product of the factors and the velocity term, per point of a block (in L1)
        w(f"    Pb = np.empty(max(1, {size})); Qb = np.empty(max(1, {size}))")
    w(f"    for b0 in range(lo, hi, max(1, {size})):")
    w(f"        b1 = min(b0 + max(1, {size}), hi)")
    for i, kind in enumerate(kinds):
        cos = f"; C{i} = Cc[{i}, b0:b1]" if kind == "revolute" else ""
        w(f"        S{i} = S[{i}, b0:b1]{cos}; A{i} = A[{i}, b0:b1]; V{i} = V[{i}, b0:b1]")
    if split:
        w("        for j0 in range(J):")
        emit_split(12)
    elif group == 1:
        w("        for j0 in range(J):")
        emit(1, 12)
    else:
        w(f"        for j0 in range(0, J - J % {group}, {group}):")
        emit(group, 12)
        w(f"        for j0 in range(J - J % {group}, J):")  # the last J mod group outputs alone
        emit(1, 12)
    return "\n".join(lines) + "\n"


def query_source(kinds: tuple[str, ...]) -> str:
    """Source of the wrappers' prologue: the query's per-output constants, once per pass (both
    chunks, and both threads, read them): the factor coefficients ``kc`` [J, n, 5] of ``W ∘ φ(q)``
    (revolute with ``c² = 1 − s²`` folded in) and the velocity weights ``pr`` = (w1∘q̇, w2∘q̇)."""
    n = len(kinds)
    lines = []
    w = lines.append
    for i, kind in enumerate(kinds):  # the query's features φ(q_i), as the kernel's features() forms them
        if kind == "revolute":
            w(f"    s = np.sin(q[{i}]); c = np.cos(q[{i}])")
            w(f"    f{i}_0 = s; f{i}_1 = c; f{i}_2 = 1.0; f{i}_3 = s * s; f{i}_4 = s * c; f{i}_5 = c * c")
        else:
            w(f"    f{i}_0 = q[{i}]; f{i}_1 = 1.0; f{i}_2 = q[{i}] * q[{i}]")
    w("    J = alpha.shape[0]")
    w(f"    kc = np.empty((J, {n}, 5)); pr = np.empty((J, 2, {n}))")
    w("    for j in range(J):")
    for i, kind in enumerate(kinds):
        k = [f"W[{i}, j, {f}] * f{i}_{f}" for f in range(6 if kind == "revolute" else 3)]
        if kind == "revolute":  # m_a = k2 + k5, k0, m_b = k3 − k5, k4, k1
            vals = [f"{k[2]} + {k[5]}", k[0], f"{k[3]} - {k[5]}", k[4], k[1]]
        else:  # k1, k0, k2
            vals = [k[1], k[0], k[2]]
        w("        " + "; ".join(f"kc[j, {i}, {f}] = {x}" for f, x in enumerate(vals)))
    w("        " + "; ".join(f"pr[j, 0, {d}] = w1[j, {d}] * v[{d}]; pr[j, 1, {d}] = w2[j, {d}] * v[{d}]" for d in range(n)))
    return "\n".join(lines) + "\n"


# fastmath lets LLVM reassociate the sums over training points (vectorisation); results differ from
# a sequential sum by round-off only. No NaN/Inf assumptions (nnan/ninf stay off), so a NaN still
# propagates to the caller's finiteness check.
_MODULE = '''"""gpfl_drake GIP posterior-mean pass for joints {kinds} (generated by gpfl_drake.fastpath._gipkernel; do not edit)."""
import numba
import numpy as np
from numba import types
from numba.extending import intrinsic

CACHE = globals().get("CACHE", True)  # set False by gpfl_drake.fastpath._kernelcache for in-memory builds
CHUNKS = {chunks}
{noinline}{vectors_512}

@numba.njit(fastmath={{"reassoc", "contract", "nsz"}}, boundscheck=False, nogil=True, error_model="numpy", cache=CACHE)
{span}
{wrappers}'''

#: After the chunk sums, in place in ``total`` [J, n + 3]: M̂ over the first n columns, then ĝ, n̂
#: and the torque ``τ = M̂ a + n̂`` (the written-out sums cost less than numpy's or BLAS's calls on
#: arrays this small, and nothing is allocated).
_FINISH = '''    J, n = wa.shape
    for j in range(J):
        fv = 0.0
        for d in range(n):
            fv += F[j, d] * v[d]
        g = sigma0[j] * total[j, n]
        nn = g + total[j, n + 1] + fv
        tau = 0.0
        for d in range(n):
            m = wa[j, d] * total[j, d]
            total[j, d] = m
            tau += m * a[d]
        total[j, n] = g
        total[j, n + 1] = nn
        total[j, n + 2] = tau + nn
'''


def module_source(kinds: tuple[str, ...], group: int = GROUP, block: int | None = BLOCK, split: bool = SPLIT) -> str:
    """The whole generated module for the joint types: the span and its parallel wrapper."""
    args = "q, v, a, W, S, Cc, A, V, alpha, w1, w2, sigma0, wa, F"
    wrappers = "".join(chunked(f"run_{threads}", "span", args, threads, span_args="kc, pr, S, Cc, A, V, alpha", size_of="S.shape[1]",
                               prologue=query_source(kinds), finish=_FINISH) for threads in THREADS)
    return _MODULE.format(kinds=list(kinds), chunks=CHUNKS, noinline=NOINLINE_SOURCE, vectors_512=VECTORS_512_SOURCE, span=kernel_source(kinds, group, block, split), wrappers=wrappers)


@lru_cache(maxsize=None)
def _module(kinds: tuple[str, ...]):
    name = "gip_" + "".join(kind[0] for kind in kinds)  # e.g. gip_rrrrrrr
    return _kernelcache.load(name, module_source(kinds), warm_up=lambda m: _warm_up(m, len(kinds)))


def compiled_pass(kinds: tuple[str, ...], threads: int = 1):
    """``run(q, v, a, W, S, Cc, A, V, alpha, w1, w2, sigma0, wa, F, out)`` on ``threads`` threads
    (:data:`THREADS`; the same results, bit for bit), compiled (machine code cached on disk,
    :mod:`gpfl_drake.fastpath._kernelcache`); it returns nothing.

    ``out`` [CHUNKS + 1, J, n + 3], zeros: ``out[i, :, :n + 2]`` receives chunk ``i``'s sums
    (``acc`` above), added in chunk order into ``res = out[CHUNKS]``; then, in place,
    ``res[:, :n] = M = wa ∘ acc[:, :n]``, ``res[:, n] = g = σ0 ∘ acc[:, n]``,
    ``res[:, n + 1] = n = g + acc[:, n + 1] + F q̇`` and ``res[:, n + 2] = M a + n``, the torque
    at the acceleration ``a``.
    """
    if not kinds or any(kind not in ("revolute", "prismatic") for kind in kinds):
        raise ValueError(f"joint kinds must be 'revolute' or 'prismatic', got {kinds!r}")
    threads = check_threads(threads)
    return getattr(_module(tuple(kinds)), f"run_{threads}")



compiled_pass.cache_clear = _module.cache_clear  # forgets the loaded modules (a later call loads them again)

def _warm_up(module, n: int, N: int = 4) -> None:
    """Call every pass once with the argument types the evaluator uses (loads or compiles them)."""
    J = n
    z = np.zeros
    for threads in THREADS:
        getattr(module, f"run_{threads}")(z(n), z(n), z(n), z((n, J, 6)), z((n, N)), z((n, N)), z((n, N)), z((n, N)), z((J, N)),
                                          z((J, n)), z((J, n)), z(J), z((J, n)), z((J, n)), z((CHUNKS + 1, J, n + 3)))
