"""Tests of gpfl_drake.fastpath._gipkernel, the compiled GIP pass: its source is specialised to the
joint types, and the generated module is cached. (Its results against the plain kernel evaluation
are checked through GIPEvaluator in test_fastpath.)"""

import pytest

from gpfl_drake.fastpath import _gipkernel, _kernelcache


def test_gip_pass_source_is_specialised_to_joint_types():
    src = _gipkernel.kernel_source(("revolute", "prismatic"))
    assert "np.sin(q[0])" in src and "np.sin(q[1])" not in src  # the prismatic joint uses q itself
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
