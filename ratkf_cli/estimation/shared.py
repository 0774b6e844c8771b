"""Per-image results shared between the filter banks of one run.

``ratkf run`` hands the same image (pixels, intrinsics, pose) to every method's bank, and
several banks compute the same thing from it: the undelayed initial state of the new
landmarks is the same for ``ekf``, ``rational`` and ``ukf`` (and for ``idp`` and
``idp-rational``) when their :class:`~ratkf_cli.estimation.params.FilterParams` are
equal. :func:`shared` computes such a result once and hands it to the next bank that
asks for the same thing.

A result is keyed by the *content* of its inputs (:func:`content_key`: the bytes, shape
and dtype of every array, compared exactly) and by a ``kind`` that names the computation
and includes every parameter it reads (compared by equality), never by the identity of
an array: an input mutated in place, or a new array with other values, is a miss, so a
stale result is never returned. Equal bytes give the same result bit for bit, because
the computation is deterministic. Cached arrays are made read-only, so a caller cannot
alter what the next caller gets.

One entry per ``kind`` (the last image), at most :data:`MAX_KINDS` kinds, one set per
thread.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Hashable
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

__all__ = ["MAX_KINDS", "clear", "content_key", "shared"]

#: Largest number of kinds kept per thread (all are dropped when it is exceeded).
MAX_KINDS = 16

_T = TypeVar("_T")
_local = threading.local()


def content_key(*arrays: NDArray[Any] | None) -> tuple[Hashable, ...]:
    """An exact key of the arrays' content: ``(dtype, shape, bytes)`` each (``None`` stays).

    Two keys are equal exactly when the arrays have the same dtype, shape and bytes.
    """
    return tuple(None if a is None else (a.dtype.str, a.shape, a.tobytes()) for a in arrays)


def _freeze(value: Any) -> None:
    """Make the arrays of ``value`` (an array or a tuple of arrays) read-only."""
    for item in value if isinstance(value, tuple) else (value,):
        if isinstance(item, np.ndarray):
            item.setflags(write=False)


def shared(kind: Hashable, key: tuple[Hashable, ...], compute: Callable[[], _T]) -> _T:
    """``compute()``, or its result from the last call with the same ``kind`` and ``key``.

    Args:
        kind: names the computation and holds every parameter it depends on (hashable,
            compared by equality; e.g. ``("ray-state", params)``).
        key: the content of its array inputs (:func:`content_key`).
        compute: the computation; it must be a deterministic function of ``kind`` and
            ``key`` and return an array or a tuple of arrays (and other values).

    Returns:
        The result; its arrays are read-only (the same objects for every caller).
    """
    pool: dict[Hashable, tuple[tuple[Hashable, ...], Any]] | None = getattr(_local, "pool", None)
    if pool is None:
        pool = _local.pool = {}
    entry = pool.get(kind)
    if entry is not None and entry[0] == key:
        result: _T = entry[1]
        return result
    value = compute()
    _freeze(value)
    if kind not in pool and len(pool) >= MAX_KINDS:
        pool.clear()
    pool[kind] = (key, value)
    return value


def clear() -> None:
    """Forget every shared result of this thread (tests)."""
    _local.pool = {}
