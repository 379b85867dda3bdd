"""Tests of gpfl_drake.fastpath._sekernel, the compiled SE passes: its exp against numpy (within one
ulp, edges never clamped to a wrong finite value) and the generated module, cached and computing."""

import numpy as np

from gpfl_drake.fastpath import _kernelcache, _sekernel


def _exp_map():
    import numba

    exp = _sekernel._exp()

    @numba.njit
    def mapped(x, out):
        for k in range(x.shape[0]):
            out[k] = exp(x[k])

    return mapped


def test_compiled_exp_within_one_ulp_of_numpy():
    rng = np.random.default_rng(11)
    x = np.concatenate([-rng.uniform(0, 700, 100_000), rng.uniform(-2, 2, 100_000), rng.uniform(0, 709, 10_000),
                        [0.0, -0.0, 1e-300, -1e-300, -700.0, 709.0, np.log(2.0), -np.log(2.0) / 2]])
    out = np.empty_like(x)
    _exp_map()(x, out)
    ref = np.exp(x)
    assert np.max(np.abs(out - ref) / np.spacing(ref)) <= 1.0


def test_compiled_exp_edges():
    x = np.array([np.nan, -800.0, -1e308, 710.0, np.inf])
    out = np.empty_like(x)
    _exp_map()(x, out)
    assert np.isnan(out[0])  # passed through, never clamped
    assert out[1] == out[2] == np.exp(_sekernel.MIN_EXPONENT)  # raised to e^-700 (a normal float, below round-off of any sum)
    assert out[3] == out[4] == np.inf


def test_the_se_passes_are_a_cached_module(tmp_path, monkeypatch):
    """The SE passes are a generated module written to the cache folder and imported from there."""
    monkeypatch.setenv(_kernelcache.ENV, str(tmp_path))
    _sekernel.compiled_passes.cache_clear()
    try:
        fl, *_ = _sekernel.compiled_passes(1)
    finally:  # later callers get their own (disk-cached) build again
        _sekernel.compiled_passes.cache_clear()
    (se_file,) = tmp_path.glob("se_n1_*.py")
    assert se_file.read_text() == _sekernel.module_source(1)
    # it computes: one training point at the query, unit weights -> exp(0) * 1
    U = np.zeros((3, 1))
    zero = np.zeros(1)
    out = np.empty((3, 1))  # two chunks and the result
    fl(zero, zero, zero, np.zeros(3), np.ones((1, 3)), U, np.zeros((1, 1)), np.ones((1, 1)), out)
    assert out[2, 0] == 1.0


def test_the_gp_fl_span_realigns_its_stack_to_64_bytes():
    """The GP-FL span's machine code aligns its stack pointer to 64 bytes on entry (its 512-bit
    spills then sit alike whatever the caller's stack depth)."""
    module = _kernelcache._run(_sekernel.module_source(2, True), "test_aligned_stack", "<test>", cache=False)
    _sekernel._warm_up(module, 2, True)
    assert "andq\t$-64, %rsp" in "".join(module.fl_span.inspect_asm().values())


def test_folded_passes_exp_has_no_overflow_branch_and_needs_none():
    """The folded module's exp drops the test for exponents above 709: its exponents cannot pass
    FOLD_LIMIT. Below 709 it is the checked exp bit for bit; on a folded model, queries far from
    the data, at a training point whose constant is at the limit, and with extreme velocities
    give the numpy closed form (no overflow, no NaN)."""
    import numba

    checked, folded = _sekernel.module_source(1, folded=False), _sekernel.module_source(1, folded=True)
    assert "math.inf if y >" in checked and "math.inf if y >" not in folded
    namespace = {}
    exec(compile(_sekernel._HEADER.replace('globals().get("CACHE", True)', "False") + _sekernel.exp_source(overflow=False), "<exp>", "exec"), namespace)
    unchecked = namespace["exp"]
    exp = _sekernel._exp()

    @numba.njit
    def both(x, a, b):
        for k in range(x.shape[0]):
            a[k] = exp(x[k])
            b[k] = unchecked(x[k])

    rng = np.random.default_rng(12)
    x = np.concatenate([rng.uniform(-800, 709, 100_000), [np.nan, -np.inf, -1e308, 350.0, 709.0]])
    a, b = np.empty_like(x), np.empty_like(x)
    both(x, a, b)
    assert np.array_equal(a, b, equal_nan=True)

    # One joint, one training point at the origin: C = -½ Σ_d W_d U_d² with U = X - μ = 0, the
    # query part c + z·U = -½ Σ W u², whatever u: e^{-½ Σ W u²} λα, the SE kernel itself.
    W = np.array([[4.0, 1e-6, 1.0]])
    mu, U, la = np.zeros(3), np.zeros((3, 1)), np.array([[2.0]])
    fl, dce, _ = _sekernel.compiled_passes(1, folded=True)
    for q, v, a_ in ((0.0, 0.0, 0.0), (1e3, 0.0, 0.0), (0.0, 1e150, 0.0), (0.5, -0.5, 2.0)):
        x3 = np.array([q, v, a_])
        want = 2.0 * np.exp(-0.5 * np.sum(W[0] * x3**2))
        out = np.empty((3, 1))
        fl(np.array([q]), np.array([v]), np.array([a_]), mu, W, U, la, out)
        got = out[2, 0]
        assert np.isfinite(got) and abs(got - want) <= 4 * np.spacing(max(want, 1e-300)) + 1e-290
    # the limit itself: a training point whose constant is -FOLD_LIMIT, queried at that point:
    # the exponent is +350 before the folded weight λα e^C brings the term back to λα
    U = np.array([[np.sqrt(2 * _sekernel.FOLD_LIMIT / 4.0)], [0.0], [0.0]])
    C = -0.5 * 4.0 * U[0, 0] ** 2
    assert _sekernel.foldable(np.array([[C]])) and not _sekernel.foldable(np.array([[C - 1.0]]))
    out = np.empty((3, 1))
    fl(U[0], np.zeros(1), np.zeros(1), mu, W, U, la * np.exp(C), out)
    got = out[2, 0]
    assert np.isclose(got, 2.0, rtol=1e-12, atol=0)


def test_blocked_dce_pass_equals_the_unblocked_one():
    """GP-FL-DCE over blocks of training points (every output per block, sums added per block) gives
    the unblocked sums to round-off, for blocks that divide the span (3 of 12 points), do not (3 of
    11) and exceed it (64); its torque pass (two sums per output, the weights combined with the
    acceleration per point) gives numpy's ``M̂ a + n̂`` of those sums, for the folded and the general
    constants."""
    n, J = 2, 2
    rng = np.random.default_rng(3)
    a = rng.normal(0, 1, n)
    q, v, mu, W = rng.normal(0, 0.5, n), rng.normal(0, 0.5, n), np.zeros(3 * n), rng.uniform(0.2, 1.0, (J, 3 * n))
    data = {}
    for N in (11, 12):
        U, H, Pn = rng.normal(0, 1, (3 * n, N)), rng.normal(0, 1, (J, n + 1, N)), rng.normal(0, 1, (J, N))
        C = -rng.uniform(0, 2, (2, J, N))  # the general passes' training constants (≤ 0)
        data[N] = U, H, Pn, C
    chunks = _sekernel.CHUNKS
    results, torques = {}, {}
    for block in (None, 3, 64):
        for folded in (True, False):
            module = _kernelcache._run(_sekernel.module_source(n, folded, dce_block=block), f"test_dce_block_{block}_{folded}", "<test>",
                                       cache=False)
            for N, (U, H, Pn, C) in data.items():
                constants = (H, Pn) if folded else (C, H, Pn)
                out = np.empty((chunks + 1, J, n + 2))
                module.dce_1(q, v, mu, W, U, *constants, out)
                results[block, folded, N] = out[chunks]
                out = np.empty((chunks + 1, J, 2))
                module.dce_torque_1(q, v, a, mu, W, U, *constants, out)
                torques[block, folded, N] = out[chunks, :, 0]
    for (block, folded, N), res in results.items():
        np.testing.assert_allclose(res, results[None, folded, N], rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(torques[block, folded, N], res[:, 1 : n + 1] @ a + res[:, n + 1], rtol=1e-13, atol=1e-14)
    assert not np.allclose(results[None, True, 11], results[None, False, 11])  # C is in the general passes' exponents


def test_the_compile_setting_is_part_of_the_cached_text(monkeypatch):
    """The DCE span's LLVM interleave is set while it compiles, not written in its code: the module
    text names it, so that the kernel cache (keyed by the text) never reuses code compiled with
    another setting."""
    text = _sekernel.module_source(2, True)
    assert f"DCE_INTERLEAVE = {_sekernel.DCE_INTERLEAVE}" in text
    monkeypatch.setattr(_sekernel, "DCE_INTERLEAVE", _sekernel.DCE_INTERLEAVE + 1)
    assert _sekernel.module_source(2, True) != text
