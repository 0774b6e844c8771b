"""Input checks and empty results shared by the filter banks (:mod:`.bank`,
:mod:`.offline_bank`)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.estimation.records import UpdateBatch

__all__ = ["as_ids", "as_px", "empty_batch", "first_occurrences"]


def as_ids(ids: NDArray[np.uint64]) -> NDArray[np.uint64]:
    """``ids`` as a flat ``(M,)`` uint64 array."""
    return np.asarray(ids, dtype=np.uint64).reshape(-1)


def as_px(name: str, px: NDArray[np.floating], m: int) -> NDArray[np.float64]:
    """``px`` as ``(m, 2)`` float64 pixels.

    Raises:
        ValueError: another shape, or a non-finite pixel (named ``name``).
    """
    a = np.asarray(px, dtype=np.float64)
    if a.shape != (m, 2):
        raise ValueError(f"{name} must have shape ({m}, 2), got {a.shape!r}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} contains non-finite pixels")
    return a


def first_occurrences(ids: NDArray[np.uint64]) -> tuple[NDArray[np.intp], bool]:
    """Indices of the first occurrence of each id, in input order; ids strictly increasing."""
    if ids.shape[0] < 2 or bool((ids[1:] > ids[:-1]).all()):
        return np.arange(ids.shape[0]), True
    _, first = np.unique(ids, return_index=True)
    return np.sort(first), False


def empty_batch() -> UpdateBatch:
    """An :class:`UpdateBatch` of no update."""
    return UpdateBatch(
        landmark_ids=np.empty(0, dtype=np.uint64),
        innovation=np.empty((0, 2)),
        nis=np.empty(0),
        r_dims=np.empty((0, 2)),
        r=np.empty(0),
        depth_before=np.empty(0),
        depth_after=np.empty(0),
        sigma_depth=np.empty(0),
        flags=np.empty(0, dtype=np.uint8),
    )
