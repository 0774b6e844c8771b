"""Reused work arrays for the element-wise filter kernels (one set per thread).

The vectorised updates evaluate a few hundred element-wise operations on ``(M,)``
component arrays. Written as plain expressions, each operation allocates a fresh
``8 M``-byte array; at ``M = 10⁴`` (80 kB, below glibc's mmap threshold) the heap grows
and is trimmed back to the OS again and again, and the page faults cost more than the
arithmetic (measured: about half the update time). The kernels therefore write into
arrays from :func:`scratch` (``out=`` arithmetic), which are allocated once per thread
and reused for every later call; only the arrays handed back to the caller are new.

Batches are processed in chunks of at most :data:`CHUNK` landmarks, so the work arrays
stay bounded (a few MB) whatever the batch size.
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["CHUNK", "Rows", "chunks", "scratch"]

#: Largest number of landmarks one kernel call works on (the work arrays are sized by it).
CHUNK = 16384

_local = threading.local()


def scratch(key: str, rows: int, m: int, dtype: Any = np.float64) -> NDArray[Any]:
    """A C-contiguous ``(rows, m)`` array reused by every call with the same ``key``.

    The content is undefined. Two arrays from the same ``key`` alias each other, so a
    kernel uses one key for itself and never calls another kernel with the same key while
    its arrays are live. One set of buffers per thread.
    """
    try:
        pool: dict[tuple[str, Any], NDArray[Any]] = _local.pool
    except AttributeError:
        pool = _local.pool = {}
    need = rows * m
    # keyed by the dtype as given (np.float64, np.bool_, ...): no np.dtype() per call
    buf = pool.get((key, dtype))
    if buf is None or buf.shape[0] < need:
        buf = np.empty(max(need, 1), dtype=dtype)
        pool[(key, dtype)] = buf
    return buf[:need].reshape(rows, m)


class Rows:
    """Hands out the rows of a scratch array; rows given back with :meth:`free` are reused.

    Reuse keeps the set of rows a kernel touches small, so more of them stay in cache
    (the last freed row is handed out first: it is the most recently used).
    """

    __slots__ = ("_arr", "_free", "_i")

    def __init__(self, arr: NDArray[Any]) -> None:
        self._arr = arr
        self._i = 0
        self._free: list[NDArray[Any]] = []

    def __call__(self) -> NDArray[Any]:
        """An unused row (a contiguous ``(m,)`` view); its content is undefined."""
        if self._free:
            return self._free.pop()
        row = self._arr[self._i]
        self._i += 1
        return row

    def free(self, *rows: NDArray[Any]) -> None:
        """Give rows back (they must come from this object and not be used afterwards)."""
        self._free.extend(rows)


def chunks(m: int) -> list[slice]:
    """Slices of at most :data:`CHUNK` of ``range(m)`` (one empty slice when ``m == 0``)."""
    if m <= CHUNK:
        return [slice(0, m)]
    return [slice(s, min(s + CHUNK, m)) for s in range(0, m, CHUNK)]
