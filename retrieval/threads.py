"""One BLAS thread for the many small products of encoding and matching.

On the shared 2-core machine OpenBLAS's thread pool fights the other processes: VLAD of 150
TUM images took 10 s with the default threads and 0.14 s with one (the products are 1000x128 by
128x64, far too small to gain from threads anyway)."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator


@contextlib.contextmanager
def single_blas() -> Iterator[None]:
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - threadpoolctl comes with scikit-learn
        yield
        return
    with threadpool_limits(limits=1, user_api="blas"):
        yield
