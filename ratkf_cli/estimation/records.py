"""Plain records exchanged between the filters and the output writer."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "FLAG_CHEIRALITY_GUARD",
    "FLAG_CORRECTED",
    "FLAG_GATED",
    "FLAG_NEGATIVE_DEPTH",
    "FLAG_NOT_CONVERGED",
    "STATUS_DIVERGED",
    "STATUS_LOST",
    "STATUS_TRACKED",
    "FrameCounts",
    "LandmarkTable",
    "UpdateBatch",
]

STATUS_TRACKED = 0
STATUS_LOST = 1
STATUS_DIVERGED = 2

FLAG_CORRECTED = 1 << 0  #: r < 1 was applied
FLAG_CHEIRALITY_GUARD = 1 << 1  #: the guard shortened the step to stay in front of the camera
FLAG_GATED = 1 << 2  #: the update was rejected by the NIS gate
FLAG_NEGATIVE_DEPTH = 1 << 3  #: the point ended behind the current camera
#: ``batch`` only: the multi-view solve did not converge (too few sightings, too short a
#: baseline, no point in front of every camera, or out of iterations); the landmark keeps
#: its undelayed initial state
FLAG_NOT_CONVERGED = 1 << 4


@dataclass(frozen=True, slots=True, eq=False)
class LandmarkTable:
    """Structure-of-arrays view of ``N`` landmarks (one row each).

    Attributes:
        ids: ``(N,)`` uint64 track ids.
        positions_xyz: ``(N, 3)`` float64 positions, world frame, metres.
        covariances: ``(N, 3, 3)`` float64 position covariances, m².
        status: ``(N,)`` uint8, one of ``STATUS_*``.
        sightings: ``(N,)`` uint32 images the track was seen in (first included).
        updates: ``(N,)`` uint32 filter updates applied.
        first_stamp_ns: ``(N,)`` int64 stamp of the first sighting, ns.
        first_uv: ``(N, 2)`` float32 raw (distorted) pixel of the first sighting.
        last_r: ``(N,)`` float64 correction coefficient of the latest update (1 = none).
        nis: ``(N,)`` float64 NIS of the latest update (0 before any update).
    """

    ids: NDArray[np.uint64]
    positions_xyz: NDArray[np.float64]
    covariances: NDArray[np.float64]
    status: NDArray[np.uint8]
    sightings: NDArray[np.uint32]
    updates: NDArray[np.uint32]
    first_stamp_ns: NDArray[np.int64]
    first_uv: NDArray[np.float32]
    last_r: NDArray[np.float64]
    nis: NDArray[np.float64]

    def __len__(self) -> int:
        return int(self.ids.shape[0])

    def take(self, rows: NDArray[np.intp]) -> LandmarkTable:
        """A table of the ``(M,)`` ``rows`` (copies, in that order)."""
        return LandmarkTable(*(getattr(self, f).take(rows, axis=0) for f in self.__slots__))


@dataclass(frozen=True, slots=True, eq=False)
class UpdateBatch:
    """Per-update diagnostics of one image for ``M`` updated (or rejected) landmarks.

    Attributes:
        landmark_ids: ``(M,)`` uint64.
        innovation: ``(M, 2)`` float64 ``z - h`` before the update, pixels.
        nis: ``(M,)`` float64 normalised innovation squared ``Δᵀ S⁻¹ Δ``.
        r_dims: ``(M, 2)`` float64 per-coordinate correction ``min(1, τ_u)``, ``min(1, τ_v)``.
        r: ``(M,)`` float64 applied coefficient (after the cheirality guard).
        depth_before: ``(M,)`` float64 depth in the current camera before the update, m.
        depth_after: ``(M,)`` float64 depth in the current camera after the update, m.
        sigma_depth: ``(M,)`` float64 standard deviation of depth after the update, m.
        flags: ``(M,)`` uint8 bit set of ``FLAG_*``.
    """

    landmark_ids: NDArray[np.uint64]
    innovation: NDArray[np.float64]
    nis: NDArray[np.float64]
    r_dims: NDArray[np.float64]
    r: NDArray[np.float64]
    depth_before: NDArray[np.float64]
    depth_after: NDArray[np.float64]
    sigma_depth: NDArray[np.float64]
    flags: NDArray[np.uint8]

    def __len__(self) -> int:
        return int(self.landmark_ids.shape[0])


@dataclass(frozen=True, slots=True)
class FrameCounts:
    """Counts of one image for one method (``FrameDiagnostics`` fields)."""

    tracked: int
    initialized: int
    updated: int
    corrected: int
    rejected: int
    diverged_total: int
    mean_nis: float
    mean_r: float
