"""Which rows of a landmark table or update batch can be written: the finite ones.

No NaN or infinity is ever written (``formats/README.md``): a landmark or update with a
non-finite value is left out of its message and counted by the writer. These masks are
computed once per table and shared by every message built from it.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.estimation.records import LandmarkTable, UpdateBatch
from ratkf_cli.output.conventions import MAX_STAMP_NS, StampRangeError

__all__ = ["finite_landmark_mask", "finite_update_mask"]


def _check_lengths(name: str, n: int, arrays: dict[str, NDArray[Any]]) -> None:
    for field, array in arrays.items():
        if array.shape[0] != n:
            raise ValueError(f"{name}.{field} has {array.shape[0]} rows, expected {n}")


def _all_finite(*arrays: NDArray[Any]) -> bool:
    """Whether every value of every array is finite (the fast path of the row masks).

    A finite sum means every term is finite (a NaN or an infinity makes any sum NaN or
    infinite); a sum that overflows only sends the caller to its row by row test.
    """
    total = 0.0
    with np.errstate(over="ignore", invalid="ignore"):
        for array in arrays:
            total += float(np.add.reduce(array, axis=None))
    return math.isfinite(total)


def finite_landmark_mask(table: LandmarkTable) -> NDArray[np.bool_]:
    """Rows of ``table`` whose every floating-point field is finite.

    Args:
        table: ``N`` landmarks.

    Returns:
        ``(N,)`` bool, ``True`` where position, covariance, first pixel, ``last_r`` and
        ``nis`` are all finite.

    Raises:
        ValueError: the table's arrays disagree in length (a programming error).
        StampRangeError: a ``first_stamp_ns`` does not fit ``builtin_interfaces/Time``.
    """
    n = len(table)
    _check_lengths(
        "LandmarkTable",
        n,
        {
            "positions_xyz": table.positions_xyz,
            "covariances": table.covariances,
            "status": table.status,
            "sightings": table.sightings,
            "updates": table.updates,
            "first_stamp_ns": table.first_stamp_ns,
            "first_uv": table.first_uv,
            "last_r": table.last_r,
            "nis": table.nis,
        },
    )
    stamps = np.asarray(table.first_stamp_ns, dtype=np.int64)
    if n and (stamps.min() < 0 or stamps.max() >= MAX_STAMP_NS):
        bad = stamps[(stamps < 0) | (stamps >= MAX_STAMP_NS)][0]
        raise StampRangeError(f"first_stamp {int(bad)!r} ns does not fit builtin_interfaces/Time")
    if _all_finite(table.positions_xyz, table.covariances, table.first_uv, table.last_r, table.nis):
        return np.ones(n, dtype=bool)
    return (
        np.isfinite(table.positions_xyz).all(axis=1)
        & np.isfinite(table.covariances.reshape(n, 9)).all(axis=1)
        & np.isfinite(table.first_uv).all(axis=1)
        & np.isfinite(table.last_r)
        & np.isfinite(table.nis)
    )


def finite_update_mask(batch: UpdateBatch) -> NDArray[np.bool_]:
    """Rows of ``batch`` whose every floating-point field is finite.

    Args:
        batch: ``M`` updates.

    Returns:
        ``(M,)`` bool.

    Raises:
        ValueError: the batch's arrays disagree in length (a programming error).
    """
    m = len(batch)
    _check_lengths(
        "UpdateBatch",
        m,
        {
            "innovation": batch.innovation,
            "nis": batch.nis,
            "r_dims": batch.r_dims,
            "r": batch.r,
            "depth_before": batch.depth_before,
            "depth_after": batch.depth_after,
            "sigma_depth": batch.sigma_depth,
            "flags": batch.flags,
        },
    )
    if _all_finite(
        batch.innovation,
        batch.nis,
        batch.r_dims,
        batch.r,
        batch.depth_before,
        batch.depth_after,
        batch.sigma_depth,
    ):
        return np.ones(m, dtype=bool)
    return (
        np.isfinite(batch.innovation).all(axis=1)
        & np.isfinite(batch.nis)
        & np.isfinite(batch.r_dims).all(axis=1)
        & np.isfinite(batch.r)
        & np.isfinite(batch.depth_before)
        & np.isfinite(batch.depth_after)
        & np.isfinite(batch.sigma_depth)
    )
