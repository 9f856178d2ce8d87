"""Thread pools of the numerical libraries.

The package's heavy work is compiled code (numba kernels) run on its own threads; the BLAS/LAPACK
calls around it are on small or tall-thin matrices (a patch's normal equations, a fit's
residuals × parameters). For such calls a BLAS thread pool mostly waits for its threads, and
its idle threads spin on the cores the package's own threads need (docs/performance.md:
``eht-vp track`` of 1000 frames 65–69 s wall with OpenBLAS's pool against 53 s on one BLAS
thread; the loop's SVDs 0.47 s against 0.024 s per call on a busy machine).
"""

from __future__ import annotations

import contextlib

__all__ = ["one_blas_thread"]


def one_blas_thread():
    """Context manager: the BLAS/LAPACK libraries on one thread while it is open (threadpoolctl;
    a no-op without it). Nesting is fine; the previous limits come back on exit."""
    try:
        from threadpoolctl import threadpool_limits  # noqa: PLC0415
    except ImportError:  # pragma: no cover - a declared dependency
        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")
