"""Thread pools of the numerical libraries.

The package's heavy work is compiled code (numba kernels) run on its own threads; the BLAS/LAPACK
calls around it are on small or tall-thin matrices (a patch's normal equations, a fit's
residuals × parameters). For such calls a BLAS thread pool mostly waits for its threads, and
its idle threads spin on the cores the package's own threads need (the figures are in
docs/performance.md).
"""

from __future__ import annotations

import contextlib
import functools

__all__ = ["one_blas_thread", "on_one_blas_thread"]


def one_blas_thread():
    """Context manager: the BLAS/LAPACK libraries on one thread while it is open (threadpoolctl;
    a no-op without it). Nesting is fine; the previous limits come back on exit."""
    try:
        from threadpoolctl import threadpool_limits  # noqa: PLC0415
    except ImportError:  # pragma: no cover - a declared dependency
        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")


def on_one_blas_thread(fn):
    """Decorator: ``fn`` runs inside :func:`one_blas_thread` (signature and docstring kept)."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with one_blas_thread():
            return fn(*args, **kwargs)

    return wrapper
