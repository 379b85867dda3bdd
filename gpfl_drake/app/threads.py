"""Thread counts of the numerical libraries for a block of work.

GP training factors many small matrices: on a shared 2-core machine, multi-threaded torch and BLAS
calls spin against each other (training ran 15× slower on two threads than on one, measured), and
an unconverged search's end point depends on the round-off of its sums, hence on the thread count.
The studies therefore train and run on one thread; a sweep task sets the count its row records.
"""

from __future__ import annotations

import contextlib

import numba
import torch
from threadpoolctl import threadpool_limits


@contextlib.contextmanager
def limited_threads(threads: int = 1):
    """Torch, BLAS/LAPACK (threadpoolctl) and numba on at most ``threads`` threads inside the block;
    the previous counts are restored on exit.

    ``threads`` : int ≥ 1 (numba's count is also capped at ``NUMBA_NUM_THREADS``).
    """
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise ValueError(f"threads must be an integer ≥ 1, got {threads!r}")
    before = torch.get_num_threads(), numba.get_num_threads()
    torch.set_num_threads(threads)
    numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
    limiter = threadpool_limits(limits=threads)
    try:
        yield
    finally:
        limiter.restore_original_limits()
        numba.set_num_threads(before[1])
        torch.set_num_threads(before[0])
