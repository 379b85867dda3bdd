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
        fl, _ = _sekernel.compiled_passes(1)
    finally:  # later callers get their own (disk-cached) build again
        _sekernel.compiled_passes.cache_clear()
    (se_file,) = tmp_path.glob("se_n1_*.py")
    assert se_file.read_text() == _sekernel.module_source(1)
    # it computes: one training point at the query, unit weights -> exp(0) * 1
    U = np.zeros((3, 1))
    zero = np.zeros(1)
    assert fl(zero, zero, zero, np.zeros(3), np.ones((1, 3)), U, np.zeros((1, 1)), np.ones((1, 1)), np.empty((2, 1)))[0] == 1.0
