"""How many simulation threads one process runs (the compiled kernel releases the GIL)."""

from __future__ import annotations

import os


def worker_threads(cap: int) -> int:
    """``MR_STRUT_WORKERS`` when it is set to a number (at least 1), else the CPU count up to
    ``cap``: each caller's own default, one rule for reading the override."""
    env = os.environ.get("MR_STRUT_WORKERS", "")
    if env.strip().isdigit():
        return max(1, int(env))
    return max(1, min(cap, os.cpu_count() or 1))


def one_blas_thread() -> None:
    """Linear algebra (OpenBLAS under NumPy and SciPy) in one thread from here on: the same sums
    in the same order wherever a job runs (a Dask worker runs BLAS in one thread), so a fit gives
    the same numbers to the last digits there and here.  The fits' matrices are small beside their
    simulations, which have the cores (``worker_threads``)."""
    from threadpoolctl import threadpool_limits

    threadpool_limits(1, user_api="blas")
