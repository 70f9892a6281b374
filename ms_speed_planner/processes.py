"""
Process-wide settings of the entry points, and child processes that never outlive their parent.

The standard library and threadpoolctl only, so that every layer can use it.
"""

from __future__ import annotations

import ctypes
import os
import signal

__all__ = ["die_with_parent", "single_threaded_blas"]

BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")
"""Environment variables that choose BLAS threads: when the user set one, :func:`single_threaded_blas` does nothing."""

_PR_SET_PDEATHSIG = 1  # linux/prctl.h


def die_with_parent() -> None:
    """
    Ask the kernel for SIGTERM when the parent dies (Linux ``PR_SET_PDEATHSIG``); elsewhere nothing.

    Call it in the child: as ``preexec_fn`` before exec, or first thing in a worker process.
    """
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    except OSError:
        pass


def single_threaded_blas() -> None:
    """
    Run the process's BLAS libraries (numpy's, scipy's and CasADi's OpenBLAS) on one thread each.

    The planner's linear algebra comes in 4 x 4 to 10 x 10 pieces, where OpenBLAS's extra threads
    do no work, but once woken (by the passenger estimator's matrix exponential) one spins on
    another CPU and takes a fifth of it from whatever runs there (docs/performance.md, "Where
    OpenBLAS's spinning thread comes from").  Sets ``OPENBLAS_NUM_THREADS=1`` for libraries loaded
    later and for child processes, and limits those already loaded (threadpoolctl).  Nothing
    happens when the user set ``OPENBLAS_NUM_THREADS`` or ``OMP_NUM_THREADS``.
    """
    if any(os.environ.get(name) for name in BLAS_THREAD_VARIABLES):
        return
    os.environ["OPENBLAS_NUM_THREADS"] = "1"
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1, user_api="blas")
