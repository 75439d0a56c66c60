"""Scoped thread settings for the fitters.

The landmark solver works on many small arrays (a few thousand numbers each), where extra
threads in torch or in the BLAS / LAPACK pools (OpenBLAS of numpy and scipy, OpenMP) only add
synchronisation: on the 2-core benchmark machine a default process (2 threads everywhere) fits
2-3.5x slower than one pinned to a single thread. :func:`scoped_threads` sets the thread count for
the duration of a call and restores every setting afterwards, so the caller sees no change.
"""

from __future__ import annotations

import contextlib
import threading

import torch

__all__ = ["scoped_threads"]

_LOCK = threading.Lock()
_CONTROLLER = None


def _controller():
    """One threadpoolctl controller of the libraries loaded so far (inspecting them costs about a
    millisecond, so it is done once; numpy, scipy's LAPACK and torch are loaded before any fit)."""
    global _CONTROLLER
    with _LOCK:
        if _CONTROLLER is None:
            from threadpoolctl import ThreadpoolController

            _CONTROLLER = ThreadpoolController()
        return _CONTROLLER


@contextlib.contextmanager
def scoped_threads(n: int | None):
    """Run the body with ``n`` threads in torch's intra-op pool and in every BLAS / OpenMP pool
    (threadpoolctl), restoring the previous settings on exit, also on an exception.
    ``None``: change nothing."""
    if n is None:
        yield
        return
    prev = torch.get_num_threads()
    with _controller().limit(limits=n):
        if prev != n:
            torch.set_num_threads(n)
        try:
            yield
        finally:
            if torch.get_num_threads() != prev:
                torch.set_num_threads(prev)
