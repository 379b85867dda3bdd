"""Tests of gpfl_drake.validation: the argument checks name the argument and what it got, refuse
booleans where numbers are expected, and accept numpy numbers as Python numbers. (Each module's
own refusal of bad settings is tested in that module's test file.)"""

import numpy as np
import pytest

from gpfl_drake.validation import boolean, integer, real, real_vector, writable_folder


def test_validation_helpers():
    assert real(3, "x") == 3.0 and integer(np.int64(4), "k") == 4
    with pytest.raises(TypeError, match="x must be a number"):
        real(True, "x")
    with pytest.raises(ValueError, match="x must be > 0"):
        real(0, "x", positive=True)
    with pytest.raises(TypeError, match="k must be an integer"):
        integer(2.0, "k")
    np.testing.assert_array_equal(real_vector(2, "v", 3, allow_scalar=True), [2.0, 2.0, 2.0])
    with pytest.raises(ValueError, match=r"v must have shape \(3,\)"):
        real_vector([1, 2], "v", 3)
    with pytest.raises(TypeError, match="real numbers"):
        real_vector(["a"], "v")


def test_numpy_numbers_are_accepted_and_stored_as_python_numbers():
    """numpy scalars and 0-d arrays are numbers too; the checks hand back Python numbers, because
    configs go into JSON metadata and cache keys."""
    for value in (np.float32(0.5), np.array(0.5), np.float64(0.5)):
        assert type(real(value, "x")) is float and real(value, "x") == 0.5
    for value in (np.int64(4), np.array(4), np.int32(4)):
        assert type(integer(value, "k")) is int and integer(value, "k") == 4
    assert type(boolean(np.bool_(True), "flag")) is bool
    with pytest.raises(TypeError, match="flag must be True or False"):
        boolean(1, "flag")
    with pytest.raises(TypeError, match="k must be an integer"):
        integer(np.bool_(True), "k")
    with pytest.raises(ValueError, match="x must be finite"):
        real(np.array(np.nan), "x")


def test_writable_folder_is_created_and_what_cannot_be_written_is_named(tmp_path):
    folder = writable_folder(tmp_path / "new" / "deep", "--out")
    assert folder.is_dir()
    (tmp_path / "file").write_text("x")
    with pytest.raises(ValueError, match="--out .*file is not a folder"):
        writable_folder(tmp_path / "file", "--out")
    with pytest.raises(ValueError, match="--cache .* cannot be written"):
        writable_folder(tmp_path / "file" / "below", "--cache")
    with pytest.raises(ValueError, match="cannot be written"):
        writable_folder("/proc/gpfl_drake_cannot_exist", "--out")  # a read-only file system
