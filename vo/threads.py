"""Thread settings for the many small matrix products of the VO back end."""

from __future__ import annotations

import contextlib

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
