"""Reused work arrays for the element-wise filter kernels (one set per thread).

The vectorised updates evaluate a few hundred element-wise operations on ``(M,)``
component arrays. Written as plain expressions, each operation allocates a fresh
``8 M``-byte array; at ``M = 10⁴`` (80 kB, below glibc's mmap threshold) the heap grows
and is trimmed back to the OS again and again, and the page faults cost more than the
arithmetic (measured: about half the update time). The kernels therefore write into
arrays from :func:`scratch` (``out=`` arithmetic), which are allocated once per thread
and reused for every later call; only the arrays handed back to the caller are new.

The work arrays start on a cache line (:data:`ALIGNMENT` bytes), and so do their rows of
4 KiB or more. numpy's own arrays start where malloc puts them (16 bytes past a page for
large ones), so every 64-byte SIMD load of an AVX-512 loop straddles two cache lines;
measured at ``M = 10⁴`` on a Xeon: a product of two rows 6.6 µs instead of 3.2 µs, the
bank updates of every method 10-20 % slower.

Batches are processed in chunks of at most :data:`CHUNK` landmarks, so the work arrays
stay bounded (a few MB) whatever the batch size.
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["ALIGNMENT", "CHUNK", "Rows", "chunks", "scratch"]

#: Largest number of landmarks one kernel call works on (the work arrays are sized by it).
CHUNK = 16384
#: Byte boundary every row of a :func:`scratch` array starts on (one cache line).
ALIGNMENT = 64
#: Rows of at least this many cache lines (4 KiB) are padded to whole lines; shorter ones
#: are packed, so that a block of them stays one contiguous array (numpy's fast path for
#: multi-row operations matters more there than the alignment of each row).
_PAD_FROM_LINES = 64

_local = threading.local()


def scratch(key: str, rows: int, m: int, dtype: Any = np.float64) -> NDArray[Any]:
    """A ``(rows, m)`` array reused by every call with the same ``key``.

    The array starts on an :data:`ALIGNMENT`-byte boundary and every row is C-contiguous.
    Rows of 4 KiB or more are padded to whole cache lines, so each of them starts on a
    boundary too, and the array itself is then C-contiguous only when ``m`` fills them.
    Its leading axis may be split by ``reshape`` (a view, e.g. ``(12, m)`` → ``(2, 6, m)``)
    but not merged with the last one (that would copy): a kernel that wants ``k`` rows of
    ``2 m`` asks for exactly that.

    The content is undefined. Two arrays from the same ``key`` alias each other, so a
    kernel uses one key for itself and never calls another kernel with the same key while
    its arrays are live. One set of buffers per thread.
    """
    try:
        pool: dict[tuple[str, Any], NDArray[Any]] = _local.pool
    except AttributeError:
        pool = _local.pool = {}
    per_line = _per_line(dtype)
    stride = m
    if m >= per_line * _PAD_FROM_LINES:  # rounded up to whole cache lines
        stride = -(-m // per_line) * per_line
    need = rows * stride
    # keyed by the dtype as given (np.float64, np.bool_, ...): no np.dtype() per call
    buf = pool.get((key, dtype))
    if buf is None or buf.shape[0] < need:
        buf = _aligned_empty(max(need, 1), dtype, per_line)
        pool[(key, dtype)] = buf
    block = buf[:need].reshape(rows, stride)
    return block if stride == m else block[:, :m]


_PER_LINE: dict[Any, int] = {}


def _per_line(dtype: Any) -> int:
    """Items of ``dtype`` in :data:`ALIGNMENT` bytes (cached per dtype as given)."""
    n = _PER_LINE.get(dtype)
    if n is None:
        n = _PER_LINE[dtype] = ALIGNMENT // np.dtype(dtype).itemsize
    return n


def _aligned_empty(n: int, dtype: Any, per_line: int) -> NDArray[Any]:
    """A new 1-D array of ``n`` items whose first item is on an :data:`ALIGNMENT` boundary."""
    raw = np.empty(n + per_line, dtype=dtype)
    skip = (-raw.ctypes.data % ALIGNMENT) // raw.itemsize  # malloc aligns to the item size
    return raw[skip : skip + n]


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
        row: NDArray[Any] = self._arr[self._i]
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
