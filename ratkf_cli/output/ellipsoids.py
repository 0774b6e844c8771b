"""Covariance ellipsoids: principal axes, the convergence test, marker ids.

The writer draws a landmark on ``/ratkf/<m>/ellipsoids`` as its :data:`ELLIPSOID_SIGMAS`
ellipsoid once it has converged (:func:`converged_mask`); its axes come from
:func:`ellipsoid_geometry` (cached across images by
:class:`~ratkf_cli.output.ellipsoid_cache.EllipsoidCache`) and the markers are encoded by
:func:`ratkf_cli.output.cdr.ellipsoid_markers_cdr`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.output.conventions import det3, rotation_quat_xyzw

__all__ = [
    "CONVERGED_SIGMA_FRACTION",
    "ELLIPSOID_SIGMAS",
    "converged_mask",
    "ellipsoid_geometry",
    "marker_ids",
]


#: The ellipsoids are drawn at this many standard deviations (scale = diameter = 2·3·√λ).
ELLIPSOID_SIGMAS = 3.0


#: A landmark has converged, and is drawn as its 3σ ellipsoid, when its largest standard
#: deviation (``sigma``, in practice along the viewing ray) is at most this fraction of its
#: distance to the camera at the map's image. A fresh landmark (σ half its initial depth)
#: is far above it; the ellipsoid of a converged one is at most 12 % of its depth long.
CONVERGED_SIGMA_FRACTION = 0.02


def ellipsoid_geometry(
    covariances: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Principal axes of ``N`` position covariances.

    Args:
        covariances: ``(N, 3, 3)`` covariances, m² (symmetrised here; negative eigenvalues
            from round-off are clamped to 0).

    Returns:
        ``(eigenvalues, quat_xyzw, sigma_max)``: ``(N, 3)`` eigenvalues (m², ascending),
        ``(N, 4)`` quaternions ``x y z w`` of the proper rotation (det +1) whose columns are
        the eigenvectors, and ``(N,)`` square root of the largest eigenvalue (m). With
        ``R`` the rotation, ``covariance = R diag(eigenvalues) Rᵀ``.
    """
    cov = np.asarray(covariances, dtype=np.float64)
    n = cov.shape[0]
    if n == 0:
        return np.zeros((0, 3)), np.zeros((0, 4)), np.zeros(0)
    sym = 0.5 * (cov + np.swapaxes(cov, 1, 2))
    eigenvalues, vectors = np.linalg.eigh(sym)
    eigenvalues = np.clip(eigenvalues, 0.0, None)
    # det = ±1 for the orthonormal eigenvector frames: the sign of the triple product is
    # the sign of det (and cheaper than LU)
    flip = det3(vectors) < 0.0
    vectors[flip, :, 2] *= -1.0  # an eigenvector's sign is free: make the frame right-handed
    quat_xyzw = rotation_quat_xyzw(vectors, right_handed=True)
    return eigenvalues, quat_xyzw, np.sqrt(eigenvalues[:, 2])


def converged_mask(
    positions_xyz: NDArray[np.float64],
    sigma_max: NDArray[np.float64],
    camera_center_w: NDArray[np.float64],
) -> NDArray[np.bool_]:
    """Landmarks that have converged (:data:`CONVERGED_SIGMA_FRACTION`).

    Args:
        positions_xyz: ``(N, 3)`` landmark positions, world frame, m.
        sigma_max: ``(N,)`` square root of the largest covariance eigenvalue, m.
        camera_center_w: ``(3,)`` camera centre at the map's image, world frame, m.

    Returns:
        ``(N,)`` true where ``sigma_max ≤ fraction · |position − camera centre|`` (false for
        a non-finite row).
    """
    positions = np.asarray(positions_xyz, dtype=np.float64).reshape(-1, 3)
    centre = np.asarray(camera_center_w, dtype=np.float64).reshape(3)
    sigma = np.asarray(sigma_max, dtype=np.float64).reshape(-1)
    with np.errstate(invalid="ignore", over="ignore"):
        depth = np.sqrt(((positions - centre) ** 2).sum(axis=1))
        return np.asarray(sigma <= CONVERGED_SIGMA_FRACTION * depth, dtype=bool)


def marker_ids(ids: NDArray[np.uint64]) -> NDArray[np.int32]:
    """Marker ids (int32) of landmark ids (uint64): the low 32 bits, two's complement.

    Args:
        ids: ``(N,)`` landmark ids.

    Returns:
        ``(N,)`` int32; ids ``2³¹ … 2³²-1`` become negative, ids from ``2³²`` wrap around
        (two landmarks share a marker id only if their ids differ by a multiple of 2³²).
    """
    return np.asarray(ids, dtype=np.uint64).astype(np.uint32).view(np.int32)
