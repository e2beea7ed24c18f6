"""Seeded scene jobs in spawned worker processes (the camera's training and calibration).

Why spawned and one BLAS thread each: every scene is rendered and identified independently,
so two workers use the two cores without oversubscribing them, and a spawned child starts
clean (no inherited session or thread pool). Results come back in job order, so what is
collected does not depend on the worker count.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from typing import Any


def parallel_map(fn: Callable[[Any], Any], jobs: Sequence[Any], init: Callable[..., None],
                 initargs: tuple[Any, ...], workers: int = 1,
                 log: Callable[[str], None] = lambda s: None, what: str = "jobs"
                 ) -> Iterator[Any]:
    """``fn`` over ``jobs`` after ``init(*initargs)`` in each worker (in-process when
    ``workers`` ≤ 1), in job order, logging progress every 5 %."""
    step = max(1, len(jobs) // 20)
    if workers <= 1:
        init(*initargs)
        results: Iterator[Any] = map(fn, jobs)
        pool = None
    else:
        # one BLAS thread per worker (read by numpy when the spawned child imports it)
        for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ.setdefault(k, "1")
        pool = ProcessPoolExecutor(workers, mp_context=get_context("spawn"),
                                   initializer=init, initargs=initargs)
        results = pool.map(fn, jobs, chunksize=8)
    try:
        for k, r in enumerate(results):
            yield r
            if (k + 1) % step == 0 or k + 1 == len(jobs):
                log(f"  {k + 1}/{len(jobs)} {what}")
    finally:
        if pool is not None:
            pool.shutdown()
