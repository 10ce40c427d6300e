"""One BLAS thread for the small-matrix work of training and evaluation.

Owns `single_threaded`: the context that limits BLAS to one thread (threadpoolctl). The
environments' small matrix products are several times faster that way on a shared 2-core
machine (OpenBLAS threads otherwise spin against torch and each other).
Must not: import torch (the classical planners' evaluation, in Ray workers too, runs
without it).
"""

from __future__ import annotations

import contextlib


def single_threaded():
    """Limit BLAS to one thread for the `with` block. No-op without threadpoolctl."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover
        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")
