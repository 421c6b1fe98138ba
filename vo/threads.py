"""Threads: BLAS limits for the VO's many small matrix products, and frame read-ahead."""

from __future__ import annotations

import contextlib
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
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


def prefetch(items: Iterable[T], work: Callable[[T], R], depth: int = 1,
             workers: int = 1) -> Iterator[tuple[T, R]]:
    """Yield ``(item, work(item))`` in order, reading up to ``depth`` items ahead in a reader
    thread and working on them in ``workers`` threads.

    OpenCV releases the GIL, so decoding and feature extraction of the next frames overlap the
    geometry of this one (the VO's per-frame work that depends only on the image). Only the
    reader thread touches ``items``; ``work`` must be safe to run in several threads at once
    when ``workers`` > 1. An exception raised while reading or working on an item is raised
    here, at that item's turn. Closing the generator early stops the read-ahead.
    """
    it = iter(items)
    end = object()
    workers = max(1, int(workers))
    depth = max(depth, workers)

    def read() -> object:
        try:
            return next(it)
        except StopIteration:
            return end

    def step(fut: Future) -> tuple[object, object]:
        x = fut.result()
        return (end, None) if x is end else (x, work(x))

    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="kartvo-read") as reader, \
            ThreadPoolExecutor(max_workers=workers, thread_name_prefix="kartvo-prefetch") as ex:
        def submit() -> Future:
            return ex.submit(step, reader.submit(read))

        pending = deque(submit() for _ in range(depth))
        try:
            while True:
                x, r = pending.popleft().result()
                if x is end:
                    return
                pending.append(submit())
                yield x, r  # type: ignore[misc]
        finally:
            for f in pending:
                f.cancel()


@contextlib.contextmanager
def opencv_threads(n: int) -> Iterator[None]:
    """OpenCV's thread count set to ``n`` inside the block (process-wide), restored after."""
    import cv2

    old = cv2.getNumThreads()
    cv2.setNumThreads(int(n))
    try:
        yield
    finally:
        cv2.setNumThreads(old)
