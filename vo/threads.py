"""Threads: BLAS limits for the VO's many small matrix products, and frame read-ahead."""

from __future__ import annotations

import contextlib
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

T = TypeVar("T")
R = TypeVar("R")

_CONTROLLER = None


def one_blas_thread():
    """Context limiting BLAS to one thread.

    The VO's matrix products are small (a 1000×128 descriptor product, BA blocks); OpenBLAS's
    thread hand-offs make them several times slower on a shared 2-core machine, and one thread
    leaves the other core to OpenCV. A no-op when threadpoolctl is unavailable.
    """
    global _CONTROLLER
    try:
        if _CONTROLLER is None:
            from threadpoolctl import ThreadpoolController

            _CONTROLLER = ThreadpoolController()
        return _CONTROLLER.limit(limits=1, user_api="blas")
    except Exception:  # threadpoolctl missing or unusable
        return contextlib.nullcontext()


def prefetch(items: Iterable[T], work: Callable[[T], R], depth: int = 1) -> Iterator[tuple[T, R]]:
    """Yield ``(item, work(item))`` in order, reading and working up to ``depth`` items ahead
    in one background thread.

    OpenCV releases the GIL, so decoding and feature extraction of the next frame overlap the
    geometry of this one (the VO's per-frame work that depends only on the image). Only the
    worker thread touches ``items``; an exception raised while reading or working on an item
    is raised here, at that item's turn. Closing the generator early stops the read-ahead.
    """
    it = iter(items)
    end = object()

    def step() -> tuple[object, object]:
        try:
            x = next(it)
        except StopIteration:
            return end, None
        return x, work(x)

    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="kartvo-prefetch") as ex:
        pending = deque(ex.submit(step) for _ in range(max(1, depth)))
        try:
            while True:
                x, r = pending.popleft().result()
                if x is end:
                    return
                pending.append(ex.submit(step))
                yield x, r  # type: ignore[misc]
        finally:
            for f in pending:
                f.cancel()
