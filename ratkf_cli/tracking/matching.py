"""Descriptor matching shared by the descriptor tracker and KLT re-identification."""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

__all__ = ["closest_claims", "ratio_matches"]


def ratio_matches(
    matcher: cv2.DescriptorMatcher,
    query: NDArray,
    train: NDArray,
    allowed: NDArray[np.bool_],
    max_distance: float,
    ratio: float,
) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.float64]]:
    """Each query row's closest allowed train row, where it passes Lowe's ratio test.

    Args:
        matcher: an OpenCV matcher of the descriptors' norm (e.g. ``BFMatcher``).
        query: ``(T, D)`` descriptors.
        train: ``(N, D)`` descriptors of the same kind.
        allowed: ``(T, N)`` pairs that may match (e.g. an epipolar gate).
        max_distance: largest accepted distance, in the matcher's norm.
        ratio: the closest distance must be below ``ratio`` times the second closest
            allowed one (a single allowed row passes).

    Returns:
        Query rows ``(R,)``, their train rows ``(R,)`` and distances ``(R,)``.
    """
    none = np.zeros(0, dtype=np.intp)
    if query.shape[0] == 0 or train.shape[0] == 0:
        return none, none, np.zeros(0)
    knn = matcher.knnMatch(query, train, k=2, mask=np.ascontiguousarray(allowed).view(np.uint8))
    rows, cols, dist = [], [], []
    for pair in knn:
        if not pair:
            continue
        second = pair[1].distance if len(pair) > 1 else np.inf
        if pair[0].distance <= max_distance and pair[0].distance < ratio * second:
            rows.append(pair[0].queryIdx)
            cols.append(pair[0].trainIdx)
            dist.append(pair[0].distance)
    return (
        np.asarray(rows, dtype=np.intp),
        np.asarray(cols, dtype=np.intp),
        np.asarray(dist, dtype=np.float64),
    )


def closest_claims(
    rows: NDArray[np.intp], cols: NDArray[np.intp], dist: NDArray[np.float64]
) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """The matches ``(R,)`` with each column kept once, by its closest row (ties: lowest
    row); returned sorted by column."""
    order = np.lexsort((rows, dist, cols))
    rows, cols = rows[order], cols[order]
    first = np.ones(cols.shape[0], dtype=bool)
    first[1:] = cols[1:] != cols[:-1]
    return rows[first], cols[first]
