"""Tests of gpfl_drake.app.threads: the thread counts inside the block and restored after it."""

import numba
import pytest
import torch
from threadpoolctl import threadpool_info

from gpfl_drake.app.threads import limited_threads


def _blas_threads():
    return [pool["num_threads"] for pool in threadpool_info()]


def test_one_thread_inside_and_the_previous_counts_after():
    before = torch.get_num_threads(), numba.get_num_threads(), _blas_threads()
    with limited_threads(1):
        assert torch.get_num_threads() == 1 and numba.get_num_threads() == 1
        assert all(count == 1 for count in _blas_threads())
    assert (torch.get_num_threads(), numba.get_num_threads(), _blas_threads()) == before


def test_the_counts_are_restored_when_the_block_raises():
    before = torch.get_num_threads()
    with pytest.raises(RuntimeError, match="inside"):
        with limited_threads(1):
            raise RuntimeError("inside")
    assert torch.get_num_threads() == before


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "1"])
def test_a_count_that_is_not_a_positive_integer_is_refused(bad):
    with pytest.raises(ValueError, match="threads must be an integer"):
        with limited_threads(bad):
            pass
