"""gpfl_drake._kernelcache: generated kernels are imported from files so numba's disk cache can keep
their machine code; only the generated text itself is ever run."""

import subprocess
import sys
import textwrap

import pytest

from gpfl_drake import _kernelcache

SOURCE = textwrap.dedent('''
    import numba

    CACHE = globals().get("CACHE", True)


    @numba.njit(cache=CACHE)
    def twice(x):
        return 2.0 * x
''')


def test_generated_source_is_written_once_and_imported(tmp_path, monkeypatch):
    monkeypatch.setenv(_kernelcache.ENV, str(tmp_path))
    module = _kernelcache.load("twice", SOURCE)
    assert module.twice(3.0) == 6.0
    (path,) = tmp_path.glob("twice_*.py")
    assert path.read_text() == SOURCE
    assert module.CACHE is True
    again = _kernelcache.load("twice", SOURCE)
    assert again.twice(4.0) == 8.0 and len(list(tmp_path.glob("twice_*.py"))) == 1


def test_a_tampered_cache_file_is_replaced_not_run(tmp_path, monkeypatch):
    monkeypatch.setenv(_kernelcache.ENV, str(tmp_path))
    _kernelcache.load("twice", SOURCE)
    (path,) = tmp_path.glob("twice_*.py")
    marker = tmp_path / "tampered-code-ran"
    path.write_text(f"open({str(marker)!r}, 'w').close()\n" + SOURCE.replace("2.0 * x", "3.0 * x"))
    module = _kernelcache.load("twice", SOURCE)
    assert module.twice(1.0) == 2.0
    assert not marker.exists()
    assert path.read_text() == SOURCE


def test_cache_off_and_unusable_folders_compile_in_memory(tmp_path, monkeypatch):
    monkeypatch.setenv(_kernelcache.ENV, "off")
    module = _kernelcache.load("twice", SOURCE)
    assert module.twice(1.5) == 3.0 and module.CACHE is False
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setenv(_kernelcache.ENV, str(blocker / "kernels"))  # cannot be created under a file
    with pytest.warns(RuntimeWarning, match="kernel cache .* not usable"):
        module = _kernelcache.load("twice", SOURCE)
    assert module.twice(2.0) == 4.0 and module.CACHE is False


def test_machine_code_is_reused_by_the_next_process(tmp_path):
    """The second process loads the compiled kernel from numba's cache instead of compiling it."""
    script = textwrap.dedent(f'''
        import os
        os.environ[{_kernelcache.ENV!r}] = {str(tmp_path)!r}
        from gpfl_drake import _kernelcache
        module = _kernelcache.load("twice", {SOURCE!r})
        assert module.twice(5.0) == 10.0
        print(module.twice.stats.cache_hits.total() if hasattr(module.twice.stats.cache_hits, "total") else sum(module.twice.stats.cache_hits.values()))
    ''')
    runs = [subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True).stdout.strip() for _ in range(2)]
    assert runs == ["0", "1"], runs
    assert list((tmp_path / "__pycache__").glob("twice_*.nbi"))


def test_the_control_loop_passes_are_cached_modules(tmp_path, monkeypatch):
    """The SE and GIP passes are generated modules written to the cache folder and imported from there."""
    import numpy as np

    from gpfl_drake import _gipkernel, _sekernel

    monkeypatch.setenv(_kernelcache.ENV, str(tmp_path))
    _sekernel.compiled_passes.cache_clear()
    _gipkernel.compiled_pass.cache_clear()
    try:
        fl, _ = _sekernel.compiled_passes(1)
        run = _gipkernel.compiled_pass(("prismatic",))
    finally:  # later callers get their own (disk-cached) builds again
        _sekernel.compiled_passes.cache_clear()
        _gipkernel.compiled_pass.cache_clear()
    (se_file,) = tmp_path.glob("se_n1_*.py")
    (gip_file,) = tmp_path.glob("gip_p_*.py")
    assert se_file.read_text() == _sekernel.module_source(1)
    assert gip_file.read_text() == _gipkernel.module_source(("prismatic",))
    # they compute: one training point at the query, unit weights -> exp(0) * 1
    U = np.zeros((3, 1))
    assert fl(np.zeros((1, 3)), np.zeros(1), U, np.zeros((1, 1)), np.ones((1, 1)), np.empty((2, 1)))[0] == 1.0
    assert callable(run)
