"""The SE posterior-mean passes as compiled loops (numba), specialised to the joint count.

With centred inputs ``u = x − μ``, ``U = X − μ`` and ``W_jd = 1/ℓ_jd²`` the SE exponent of output
``j`` at training point ``k`` is ``C_jk + c_j + Σ_d z_jd U_dk`` with the training constant
``C_jk = −½ Σ_d W_jd U_dk²``, and per query ``c_j = −½ Σ_d W_jd u_d²``, ``z_jd = W_jd u_d``.

One pass over the training points forms each exponent, its exponential and the weighted sums,
with no intermediate arrays:

- GP-FL: ``f̂_j = Σ_k e^{…} λα_jk`` over all 3n inputs;
- GP-FL-DCE: two exponents per point, over the positions alone (ĝ and M̂, against the weights
  ``H`` of the training-set constants at ``q̇ = 0``, ``q̈ ∈ {0, 1_j}``) and over positions and
  velocities (n̂, against ``Pn``);
- GP-FL-DCE's torque ``M̂ a + n̂`` alone: the same two exponents, M̂'s weights combined with the
  acceleration per point (``H_k · a``), two running sums per output instead of n + 2 (ĝ's weights
  not read) — the components pass's nine sums per output, with four vector iterations in flight,
  do not fit the registers and spill.

Where no exponent can leave ±350 (:func:`foldable`; the iiwa models are far inside), ``e^C`` is
folded into the weights once, at construction, and the passes read one array and add one term
fewer per output and training point (the *folded* module); otherwise the general module keeps
``C`` in the exponent. Each is built only for the models that need it.

The sums over inputs are written out in generated source, so that LLVM vectorises over training
points (512-bit vectors where the CPU has them, a per-function attribute,
:data:`~gpfl_drake.fastpath._codegen.VECTORS_512_SOURCE`); each GP-FL loop serves two outputs
(:data:`GROUP`), so that every training input it loads feeds two exponents, and each GP-FL-DCE
loop one, with four vector iterations in flight (:data:`DCE_GROUP`, :data:`DCE_INTERLEAVE`), every
output over one block of training points before the next (:data:`DCE_BLOCK`). The query's ``z`` and
``c`` are formed in the compiled wrapper too. The exponential is :func:`exp`, written here so that it vectorises (numba's own
``math.exp`` is a scalar libm call, 3× slower than the whole rest of the pass): Cody-Waite
reduction by ln 2, rounded by the ``1.5 · 2^52 + 1023`` shift whose last bits, shifted, are ``2^k``, and a
degree-11 near-minimax polynomial (:data:`EXP_POLYNOMIAL`), within 1 ulp of ``numpy.exp`` over
``[−700, 709]`` (tested). Exponents below −700 are raised to −700 (e^−700 ≈ 1e−304 is still a
normal float; subnormal results would slow every later operation 100×); a NaN is passed through.
Above 709 it gives +inf; the folded module's ``exp`` leaves that test out (its exponents cannot pass
:data:`FOLD_LIMIT`), which made its passes 9-16 % faster (benchmarks/README.md).

Each pass splits the training points into ``CHUNKS`` fixed halves, summed in a fixed order, and has
two wrappers over one noinline span (:mod:`gpfl_drake.fastpath._codegen`): on the calling thread or
on two of numba's threads, the same bits either way. Compilation: once per joint count and module
(tens of seconds; benchmarks/README.md); the generated module is a file in the kernel cache
(:mod:`gpfl_drake.fastpath._kernelcache`), so later processes load numba's machine code instead.
"""

from __future__ import annotations

import operator
from contextlib import contextmanager
from functools import lru_cache

import numpy as np

from gpfl_drake.fastpath import _kernelcache
from gpfl_drake.fastpath._codegen import ALIGNED_STACK_SOURCE, CHUNKS, NOINLINE_SOURCE, THREADS, VECTORS_512_SOURCE, check_threads, chunked

#: Exponents below this are raised to it before ``exp`` (see the module docstring).
MIN_EXPONENT = -700.0
_MAX_EXPONENT = 709.0  # e^709.78 overflows; above this the result is +inf


_HEADER = """import math

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

CACHE = globals().get("CACHE", True)  # set False by gpfl_drake.fastpath._kernelcache for in-memory builds
"""


#: ``e^r`` on ``|r| ≤ ln 2 / 2`` as a degree-11 polynomial, highest power first: the
#: near-minimax (Chebyshev) fit ``mpmath.chebyfit(mpmath.exp, [−a, a], 12)`` with
#: ``a = (ln 2 / 2)(1 + 1e-6)``, 40 digits, rounded to float64; relative error 4.5e-18 (0.04 ulp),
#: where a Taylor polynomial needs degree 13 for the same (two FMAs more per exponential).
EXP_POLYNOMIAL = (2.5110037721946562e-08, 2.7632639789868395e-07, 2.7557240918265525e-06, 2.480148548192088e-05,
                  0.00019841269890047406, 0.0013888888952315155, 0.008333333333319601, 0.04166666666648809,
                  0.1666666666666668, 0.5000000000000019, 1.0, 1.0)


def exp_source(overflow: bool = True) -> str:
    """Source of the vectorisable ``exp`` (and the float64 ↔ int64 bitcasts it needs).

    ``overflow=False``: without the test for exponents above 709 (+inf there), for passes whose
    exponents cannot exceed :data:`FOLD_LIMIT` (the folded ones: see :func:`foldable`), two vector
    operations fewer per exponential; up to 709 it is the same function, bit for bit."""
    log2e, ln2_hi, ln2_lo = 1.4426950408889634, 6.93147180369123816490e-01, 1.90821492927058770002e-10
    # t = y log2e + shift rounds y log2e to an integer k and holds k + 1023 in t's last 12 bits
    # (1.5 · 2^52 has none set), so bits(t) << 52 are the bits of 2^k: no bias to add
    shift = 1.5 * 2.0**52 + 1023.0
    assert int(np.float64(1.5 * 2.0**52).view(np.int64)) % 4096 == 0
    horner = "\n".join(f"    p = p * r + {c!r}" for c in EXP_POLYNOMIAL[1:])
    # Only "contract" (FMA): reassociation would undo the two-part reduction by ln 2. The flags are
    # per instruction, so they hold where LLVM inlines this into the passes.
    return f"""
@intrinsic
def as_float(typingctx, bits):
    \"\"\"Reinterpret int64 bits as a float64 (LLVM bitcast; vectorises).\"\"\"
    if bits != types.int64:
        return None

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.DoubleType())

    return types.float64(types.int64), codegen


@intrinsic
def as_int(typingctx, x):
    \"\"\"Reinterpret float64 bits as an int64 (LLVM bitcast; vectorises).\"\"\"
    if x != types.float64:
        return None

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.IntType(64))

    return types.int64(types.float64), codegen


@numba.njit(fastmath={{"contract"}}, error_model="numpy", cache=CACHE)
def exp(x):
    y = {MIN_EXPONENT!r} if x < {MIN_EXPONENT!r} else x  # a NaN stays NaN (the comparison is false) and comes out NaN
    t = y * {log2e!r} + {shift!r}  # k = round(y / ln 2) in t's last bits
    kf = t - {shift!r}
    r = (y - kf * {ln2_hi!r}) - kf * {ln2_lo!r}  # |r| <= ln2 / 2 (+ rounding)
    p = {EXP_POLYNOMIAL[0]!r}
{horner}
    scale = as_float(as_int(t) << 52)  # 2^k, k in [-1010, 1023]: a normal float (the shift's own bits leave at the top)
    return {f"math.inf if y > {_MAX_EXPONENT!r} else p * scale" if overflow else "p * scale"}
"""


@lru_cache(maxsize=None)
def _exp():
    """The vectorisable ``exp``, compiled (for tests and callers outside the passes)."""
    return _kernelcache.load("se_exp", _HEADER + exp_source(), warm_up=lambda m: m.exp(0.0)).exp


_NOINLINE_CALL = "    noinline()"


def _sum(terms: list[str]) -> str:
    return " + ".join(terms)


#: Outputs per loop over the training points in the GP-FL pass: each training input loaded once
#: serves the exponents of two outputs (measured on the 2-core CI machine, one thread: GP-FL
#: 22-38 % faster than one output per loop; three per loop was slower than two).
GROUP = 2

#: The same for the GP-FL-DCE pass: one output per loop, compiled with LLVM's loop interleave
#: fixed at :data:`DCE_INTERLEAVE`: 11-14 % faster than two outputs per loop (same-process A/B,
#: benchmarks/README.md).
DCE_GROUP = 1

#: LLVM's loop interleave count while the GP-FL-DCE spans compile (:func:`_vector_interleave`):
#: four vector iterations in flight. Blocked (:data:`DCE_BLOCK`), on an AMD EPYC (AVX2): 0.88-0.89
#: of two, LLVM's own choice there the same as two; two was chosen before blocking, on an AVX-512
#: Xeon, where LLVM's own choice spilled the sums of two outputs per loop (benchmarks/README.md).
DCE_INTERLEAVE = 4

#: Training points per block of the GP-FL-DCE pass: every output's loop runs over one block (its
#: 2n input rows and the output's n + 2 weight rows, 184 bytes a point for the iiwa, 94 KB for 512)
#: before the next block is read, so the inputs come from L3 once per pass instead of once per
#: output (an AMD EPYC, same-process A/B: 0.87-0.93 of the same pass without blocks;
#: benchmarks/README.md). None: each output over all points in turn.
DCE_BLOCK = 512


def _groups(lines: list[str], emit, group: int = GROUP) -> None:
    """Outputs ``j0 .. j0 + group − 1`` per loop: groups, then the last ``J mod group`` outputs alone."""
    lines.append("    J = z.shape[0]")
    if group == 1:
        lines.append("    for j0 in range(J):")
        emit(1)
        return
    lines.append(f"    for j0 in range(0, J - J % {group}, {group}):")
    emit(group)
    lines.append(f"    for j0 in range(J - J % {group}, J):")
    emit(1)


def fl_source(D: int, folded: bool = False) -> str:
    """``span(z, c, U, C, la, lo, hi, acc)``: ``acc[j] = Σ_k exp(C_jk + c_j + Σ_d z_jd U_dk) la_jk``;
    ``folded``: ``span(z, c, U, la, lo, hi, acc)`` with ``e^C`` already in ``la`` (:func:`foldable`)."""
    L = [f"def span(z, c, U, {'' if folded else 'C, '}la, lo, hi, acc):", _NOINLINE_CALL, "    vectors_512()", "    aligned_stack()"]
    w = L.append

    def emit(G):
        for g in range(G):
            w("        " + "; ".join(f"z{g}_{d} = z[j0 + {g}, {d}]" for d in range(D)))
            load_C = "" if folded else f"C{g} = C[j0 + {g}, lo:hi]; "
            w(f"        c{g} = c[j0 + {g}]; {load_C}l{g} = la[j0 + {g}, lo:hi]; t{g} = 0.0")
        w("        " + "; ".join(f"U{d} = U[{d}, lo:hi]" for d in range(D)))
        w("        for k in range(hi - lo):")
        w("            " + "; ".join(f"u{d} = U{d}[k]" for d in range(D)))
        for g in range(G):
            C = "" if folded else f"C{g}[k] + "
            w(f"            t{g} += exp({C}c{g} + {_sum([f'z{g}_{d} * u{d}' for d in range(D)])}) * l{g}[k]")
        w("        " + "; ".join(f"acc[j0 + {g}] = t{g}" for g in range(G)))

    _groups(L, emit)
    return "\n".join(L) + "\n"


def dce_source(n: int, folded: bool = False, block: int | None = DCE_BLOCK, torque: bool = False) -> str:
    """``span(z, c, U, C, H, Pn, lo, hi, acc)``: with ``e_q`` over the n positions and ``e_qv`` over
    positions and velocities, ``acc[j, i] = Σ_k exp(e_q) H[j, i, k]`` (i ≤ n) and
    ``acc[j, n + 1] = Σ_k exp(e_qv) Pn[j, k]``; ``folded``: ``span(z, c, U, H, Pn, lo, hi, acc)``
    with ``e^{C_q}`` in ``H`` and ``e^{C_q + C_v}`` in ``Pn`` (:func:`foldable`). ``block``: every
    output over each ``block`` training points before the next (None: each output over all).

    ``torque``: ``span(z, c, U, [C,] H, Pn, a, lo, hi, acc)`` with only the torque's two sums,
    ``acc[j, 0] = Σ_k exp(e_q) Σ_i a_i H[j, 1 + i, k]`` (``M̂ a``: the weights combined per point
    first) and ``acc[j, 1] = Σ_k exp(e_qv) Pn[j, k]`` (``n̂``): two running sums per output
    instead of n + 2, ĝ's weights not read."""
    args = f"z, c, U, {'' if folded else 'C, '}H, Pn, {'a, ' if torque else ''}lo, hi, acc"
    L = [f"def span({args}):", _NOINLINE_CALL, "    vectors_512()"]
    w = L.append
    p = "        " if block is None else "            "
    lo, hi = ("lo", "hi") if block is None else ("b0", "b1")

    def emit(G):
        for g in range(G):
            w(p + "; ".join(f"z{g}_{d} = z[j0 + {g}, {d}]" for d in range(2 * n)))
            load_C = "" if folded else f"Cq{g} = C[0, j0 + {g}, {lo}:{hi}]; Cv{g} = C[1, j0 + {g}, {lo}:{hi}]; "
            w(p + f"cq{g} = c[0, j0 + {g}]; cv{g} = c[1, j0 + {g}]; {load_C}p{g} = Pn[j0 + {g}, {lo}:{hi}]")
            w(p + "; ".join(f"H{g}_{i} = H[j0 + {g}, {i}, {lo}:{hi}]" for i in range(1 if torque else 0, n + 1)))
            w(p + "; ".join(f"t{g}_{i} = 0.0" for i in (range(2) if torque else range(n + 2))))
        if block is None:
            w(p + "; ".join(f"U{d} = U[{d}, lo:hi]" for d in range(2 * n)))
        w(p + f"for k in range({hi} - {lo}):")
        w(p + "    " + "; ".join(f"u{d} = U{d}[k]" for d in range(2 * n)))
        for g in range(G):
            Cq, Cv = ("", "") if folded else (f"Cq{g}[k] + ", f"Cv{g}[k] + ")
            w(p + f"    e{g} = {Cq}cq{g} + {_sum([f'z{g}_{d} * u{d}' for d in range(n)])}")
            w(p + f"    f{g} = e{g} + {Cv}cv{g} + {_sum([f'z{g}_{d} * u{d}' for d in range(n, 2 * n)])}")
            if torque:
                w(p + f"    t{g}_0 += exp(e{g}) * ({_sum([f'a_{i} * H{g}_{i + 1}[k]' for i in range(n)])})")
                w(p + f"    t{g}_1 += exp(f{g}) * p{g}[k]")
                continue
            w(p + f"    a{g} = exp(e{g})")
            for i in range(n + 1):
                w(p + f"    t{g}_{i} += a{g} * H{g}_{i}[k]")
            w(p + f"    t{g}_{n + 1} += exp(f{g}) * p{g}[k]")
        for g in range(G):
            w(p + "; ".join(f"acc[j0 + {g}, {i}] {'=' if block is None else '+='} t{g}_{i}" for i in (range(2) if torque else range(n + 2))))

    if torque:
        L.append("    " + "; ".join(f"a_{i} = a[{i}]" for i in range(n)))
    if block is None:
        _groups(L, emit, DCE_GROUP)
    else:
        w("    J = z.shape[0]")
        w(f"    for j in range(J):\n        for i in range({2 if torque else n + 2}):\n            acc[j, i] = 0.0")
        w(f"    for b0 in range(lo, hi, {int(block)}):")
        w(f"        b1 = min(b0 + {int(block)}, hi)")
        w("        " + "; ".join(f"U{d} = U[{d}, b0:b1]" for d in range(2 * n)))
        assert DCE_GROUP == 1
        w("        for j0 in range(J):")
        emit(1)
    return "\n".join(L) + "\n"


#: Folding ``e^C`` into the weights is exact while no exponent leaves a safe range: the full
#: exponent ``C + c + z·U`` is ≤ 0, so the query part ``c + z·U`` is at most ``−C``; with
#: ``−C ≤ FOLD_LIMIT`` it stays ≤ 350 (``e^350 ≈ 1e152``) and the folded weight ``w e^C`` keeps
#: its sign and at least ``1e-152`` of its size. Beyond that the general passes (``C`` in the
#: exponent) are used.
FOLD_LIMIT = 350.0


def foldable(*C: np.ndarray) -> bool:
    """Whether training constants ``C`` (each ≤ 0; their sum per point for GP-FL-DCE's n̂) may be folded."""
    return all(bool(np.all(np.isfinite(c)) and np.min(c, initial=0.0) >= -FOLD_LIMIT) for c in C)


# "reassoc" lets LLVM vectorise the sums over training points (round-off-level changes only);
# never nnan/ninf, so a NaN reaches the caller's finiteness checks.
_SPAN = '@numba.njit(fastmath={"reassoc", "contract", "nsz"}, boundscheck=False, nogil=True, error_model="numpy", cache=CACHE)'


def _prologue(n: int, groups: int, one_sum: bool) -> str:
    """A query's constants, formed inside the compiled wrapper from its ``groups`` input vectors
    (``x0 = q, x1 = v[, x2 = q̈]``): with ``u = x − μ``, ``z_jd = W_jd u_d`` [J, groups · n] and
    ``c[g, j] = −½ Σ_d W_jd u_d²`` over the inputs of group ``g`` (``one_sum``: ``c[j]``, over all)."""
    D = groups * n
    lines = ["    J = W.shape[0]", f"    z = np.empty((J, {D}))", "    c = np.empty(J)" if one_sum else f"    c = np.empty(({groups}, J))",
             "    for j in range(J):"]
    for g in range(groups):
        acc = "s0" if one_sum else f"s{g}"
        if g == 0 or not one_sum:
            lines.append(f"        {acc} = 0.0")
        lines += [f"        for d in range({n}):", f"            u = x{g}[d] - mu[{g * n} + d]",
                  f"            z[j, {g * n} + d] = W[j, {g * n} + d] * u", f"            {acc} += W[j, {g * n} + d] * u * u"]
    lines += ["        c[j] = -0.5 * s0"] if one_sum else [f"        c[{g}, j] = -0.5 * s{g}" for g in range(groups)]
    return "\n".join(lines) + "\n"


def _wrappers(n: int, folded: bool) -> str:
    C = "" if folded else "C, "
    text = ""
    for threads in THREADS:
        text += chunked(f"fl_{threads}", "fl_span", f"x0, x1, x2, mu, W, U, {C}la", threads, span_args=f"z, c, U, {C}la",
                        prologue=_prologue(n, 3, one_sum=True))
        text += chunked(f"dce_{threads}", "dce_span", f"x0, x1, mu, W, U, {C}H, Pn", threads, span_args=f"z, c, U, {C}H, Pn",
                        prologue=_prologue(n, 2, one_sum=False))
        text += chunked(f"dce_torque_{threads}", "dce_torque_span", f"x0, x1, x2, mu, W, U, {C}H, Pn", threads,
                        span_args=f"z, c, U, {C}H, Pn, x2", prologue=_prologue(n, 2, one_sum=False),
                        finish="    for j in range(total.shape[0]):\n        total[j, 0] += total[j, 1]  # M̂ a + n̂\n")
    return text


def module_source(n: int, folded: bool = False, dce_block: int | None = DCE_BLOCK) -> str:
    """The whole generated module for ``n`` joints: ``exp``, the two spans and their wrappers
    (``folded``: the spans without ``C``, for weights that carry ``e^C``; ``dce_block``: the
    GP-FL-DCE span blocked over that many training points, :func:`dce_source`)."""
    fl_span = fl_source(3 * n, folded).replace("def span(", "def fl_span(", 1)
    dce_span = dce_source(n, folded, dce_block).replace("def span(", "def dce_span(", 1)
    dce_torque_span = dce_source(n, folded, dce_block, torque=True).replace("def span(", "def dce_torque_span(", 1)
    kind = ", training constants folded into the weights" if folded else ""
    return (f'"""gpfl_drake SE posterior-mean passes for n = {n} joints{kind} (generated by gpfl_drake.fastpath._sekernel; do not edit)."""\n'
            + _HEADER + f"CHUNKS = {CHUNKS}\n"
            # the compile setting of the DCE span (_warm_up), in the text so that the kernel cache's
            # key (the text's hash) changes with it and never reuses code compiled with another
            + f"DCE_INTERLEAVE = {DCE_INTERLEAVE}  # LLVM's loop interleave while dce_span compiles\n" + exp_source(overflow=not folded) + NOINLINE_SOURCE + VECTORS_512_SOURCE + ALIGNED_STACK_SOURCE + "\n\n"
            + _SPAN + "\n" + fl_span + "\n\n" + _SPAN + "\n" + dce_span + "\n\n" + _SPAN + "\n" + dce_torque_span + _wrappers(n, folded))


@lru_cache(maxsize=None)
def _module(n: int, folded: bool):
    if isinstance(n, bool):
        raise TypeError(f"the number of joints must be an integer, got {n!r}")
    n = operator.index(n)
    if n < 1:
        raise ValueError(f"need a positive number of joints, got n={n}")
    name = f"se_n{n}_folded" if folded else f"se_n{n}"
    return _kernelcache.load(name, module_source(n, folded), warm_up=lambda m: _warm_up(m, n, folded))


def compiled_passes(n: int, threads: int = 1, folded: bool = False):
    """``(fl, dce, dce_torque)`` for ``n`` joints on ``threads`` threads (:data:`THREADS`), compiled (machine
    code cached on disk, :mod:`gpfl_drake.fastpath._kernelcache`):

    - ``fl(q [n], v [n], q̈ [n], mu [3n], W [J, 3n], U [3n, N], C [J, N], la [J, N], out [CHUNKS + 1, J])``:
      ``f̂ [J]`` into ``out[CHUNKS]``
    - ``dce(q [n], v [n], mu [3n], W [J, 3n], U [≥2n, N], C [2, J, N], H [J, n + 1, N], Pn [J, N],
      out [CHUNKS + 1, J, n + 2])``: ``[J, n + 2]`` (ĝ, M̂ columns, n̂) into ``out[CHUNKS]``
    - ``dce_torque(q [n], v [n], a [n], mu, W, U, C, H, Pn, out [CHUNKS + 1, J, 2])``: GP-FL-DCE's
      torque ``M̂ a + n̂`` [J] into ``out[CHUNKS, :, 0]`` (two running sums per output, :func:`dce_source`)

    (``μ`` the training mean, ``W = 1/ℓ²``; each forms its ``z`` and ``c`` inside; ``out[:CHUNKS]``
    receives the chunks' sums, :func:`~gpfl_drake.fastpath._codegen.chunked`; nothing is returned.)

    ``folded``: the same without ``C``, for weights that carry ``e^C`` (:func:`foldable`). Both
    thread counts give the same results, bit for bit.
    """
    threads = check_threads(threads)
    module = _module(n, bool(folded))
    return getattr(module, f"fl_{threads}"), getattr(module, f"dce_{threads}"), getattr(module, f"dce_torque_{threads}")

compiled_passes.cache_clear = _module.cache_clear  # forgets the loaded modules (a later call loads them again)

def _warm_up(module, n: int, folded: bool, N: int = 4) -> None:
    """Call every pass once with the argument types the evaluator uses (loads or compiles them)."""
    J, U = n, np.zeros((3 * n, N))
    C_fl, C_dce = (() if folded else (np.zeros((J, N)),)), (() if folded else (np.zeros((2, J, N)),))
    for threads in THREADS:
        getattr(module, f"fl_{threads}")(np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(3 * n), np.zeros((J, 3 * n)), U, *C_fl,
                                         np.zeros((J, N)), np.empty((CHUNKS + 1, J)))
    with _vector_interleave(DCE_INTERLEAVE):  # the DCE span compiles in its first wrapper's call
        for threads in THREADS:
            getattr(module, f"dce_{threads}")(np.zeros(n), np.zeros(n), np.zeros(3 * n), np.zeros((J, 3 * n)), U, *C_dce,
                                              np.zeros((J, n + 1, N)), np.zeros((J, N)), np.empty((CHUNKS + 1, J, n + 2)))
            getattr(module, f"dce_torque_{threads}")(np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(3 * n), np.zeros((J, 3 * n)), U, *C_dce,
                                                     np.zeros((J, n + 1, N)), np.zeros((J, N)), np.zeros((CHUNKS + 1, J, 2)))


@contextmanager
def _vector_interleave(count: int):
    """LLVM's loop interleave count fixed at ``count`` (``-force-vector-interleave``) while the block
    runs, then left to LLVM again (0, its default).

    LLVM's options are process-wide: a numba function that another thread compiles meanwhile gets
    it too (its speed changes, and the order of sums it vectorises with reassociation, i.e. their
    round-off; nothing else). Where the machine code comes from numba's cache nothing is compiled.
    """
    import llvmlite.binding as llvm

    llvm.set_option("gpfl_drake", f"-force-vector-interleave={int(count)}")
    try:
        yield
    finally:
        llvm.set_option("gpfl_drake", "-force-vector-interleave=0")
