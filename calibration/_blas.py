"""Single-threaded BLAS for the calibrations: their matrices are a few hundred wide, and on a
shared machine OpenBLAS's thread pool spins ~15× slower than one thread (measured on a
700×700 Cholesky under load). threadpoolctl ships with scikit-learn."""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import TypeVar

from threadpoolctl import threadpool_limits

F = TypeVar("F", bound=Callable)


def single_blas_thread(fn: F) -> F:
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with threadpool_limits(1, user_api="blas"):
            return fn(*args, **kwargs)

    return wrapper  # type: ignore[return-value]
