"""Tests of gpfl_drake.fastpath._gipkernel, the compiled GIP pass: its source is specialised to the
joint types, and the generated module is cached. (Its results against the plain kernel evaluation
are checked through GIPEvaluator in test_fastpath.)"""

import pytest

from gpfl_drake.fastpath import _gipkernel, _kernelcache


def test_gip_pass_source_is_specialised_to_joint_types():
    src = _gipkernel.module_source(("revolute", "prismatic"))
    assert "np.sin(q[0])" in src and "np.sin(q[1])" not in src  # the prismatic joint uses q itself
    assert src.count("np.sin(q[0])") == len(_gipkernel.THREADS)  # once per wrapper (per pass), not per chunk
    with pytest.raises(ValueError, match="revolute"):
        _gipkernel.compiled_pass(("revolute", "helical"))


def test_the_gip_pass_is_a_cached_module(tmp_path, monkeypatch):
    """The GIP pass is a generated module written to the cache folder and imported from there."""
    monkeypatch.setenv(_kernelcache.ENV, str(tmp_path))
    _gipkernel.compiled_pass.cache_clear()
    try:
        run = _gipkernel.compiled_pass(("prismatic",))
    finally:  # later callers get their own (disk-cached) build again
        _gipkernel.compiled_pass.cache_clear()
    (gip_file,) = tmp_path.glob("gip_p_*.py")
    assert gip_file.read_text() == _gipkernel.module_source(("prismatic",))
    assert callable(run)


def test_blocked_gip_pass_equals_the_unblocked_one():
    """The GIP pass over blocks of training points (every output per block, sums added per block),
    with one or two outputs per fused loop or in the split loops (one per joint factor, SPLIT),
    gives the same sums to round-off, for blocks that divide the span, do not, and exceed it, and
    an odd output count."""
    import numpy as np

    from gpfl_drake.fastpath._codegen import CHUNKS

    kinds, J, N = ("revolute", "prismatic"), 3, 11
    n = len(kinds)
    rng = np.random.default_rng(5)
    a = rng.normal(0, 1, n)
    args = (rng.normal(0, 1, n), rng.normal(0, 1, n), a, rng.normal(0, 1, (n, J, 6)), rng.uniform(-1, 1, (n, N)), rng.uniform(-1, 1, (n, N)),
            rng.normal(0, 1, (n, N)), rng.normal(0, 1, (n, N)), rng.normal(0, 1, (J, N)), rng.normal(0, 1, (J, n)), rng.normal(0, 1, (J, n)),
            rng.normal(0, 1, J), rng.normal(0, 1, (J, n)), rng.normal(0, 1, (J, n)))
    results = {}
    variants = ((2, None, False), (1, None, False), (1, 3, False), (2, 4, False), (1, 64, False), (1, None, True), (1, 3, True), (1, 64, True))
    for group, block, split in variants:
        source = _gipkernel.module_source(kinds, group, block, split)
        module = _kernelcache._run(source, f"test_gip_{group}_{block}_{split}", "<test>", cache=False)
        out = np.zeros((CHUNKS + 1, J, n + 3))
        module.run_1(*args, out)
        results[group, block, split] = out[CHUNKS]  # M̂, ĝ, n̂, M̂ a + n̂
    for key, res in results.items():
        np.testing.assert_allclose(res, results[2, None, False], rtol=1e-13, atol=1e-14)
    res = results[1, 64, True]
    np.testing.assert_allclose(res[:, n + 2], res[:, :n] @ a + res[:, n + 1], rtol=1e-14, atol=1e-14)
    with pytest.raises(ValueError, match="one output per loop"):
        _gipkernel.kernel_source(kinds, group=2, split=True)
