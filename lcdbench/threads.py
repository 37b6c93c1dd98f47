"""Thread limits for stages that lose from a threaded BLAS, and for compiled (numba) kernels."""

from __future__ import annotations

import contextlib


def one_blas_thread() -> contextlib.AbstractContextManager:
    """BLAS on one thread for the enclosed block.

    Measured on 2 shared cores: after a numpy matmul, OpenBLAS's spinning worker threads made the
    next Open3D ray cast about 1.7x slower (36 -> 61 ms per simulated scan), and tiny per-frame
    products (M2DP) ran 5x slower threaded. threadpoolctl comes with scikit-learn; without it,
    nothing changes.
    """
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")


def kernel_threads(available: int) -> int:
    """Threads for a compiled (numba) kernel: `available`, at most OMP_NUM_THREADS when that
    is set (the process executor sets it in each worker, so workers do not oversubscribe)."""
    import os

    limit = os.environ.get("OMP_NUM_THREADS", "").strip()
    if limit.isdigit() and int(limit) > 0:
        return max(1, min(available, int(limit)))
    return max(1, available)


def prefer_openmp_layer() -> None:
    """Make numba's parallel kernels try its OpenMP threading layer first, then its own
    workqueue, TBB last. Its default order tries TBB first; where Open3D has loaded its own,
    older TBB into the process (any run that simulates scans), numba then prints a NumbaWarning
    that TBB is too old and falls back to OpenMP anyway. Call before the first parallel kernel
    runs."""
    import numba

    numba.config.THREADING_LAYER_PRIORITY = ["omp", "workqueue", "tbb"]
