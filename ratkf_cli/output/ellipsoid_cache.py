"""Ellipsoid geometry of a method's map, reused from its previous map where nothing changed.

Between two maps of one method only the landmarks updated or created in between change
covariance (on the corridor sample, 30-80 % of a map ten images later; fewer as the map
grows), yet :func:`~ratkf_cli.output.ellipsoids.ellipsoid_geometry` (an ``eigh`` and a
quaternion conversion per row) is the largest cost of a map. :class:`EllipsoidCache`
keeps the previous map's kept rows (ids, covariance bits, geometry) and decomposes only
the rows whose covariance is new.

Exact by construction: a row is reused only when its landmark id is found in the previous
map *and* its ``3 × 3`` covariance has the same bits (all 9 ``float64`` entries, compared
as ``uint64``, so ``-0.0`` and ``+0.0`` differ). The geometry of a row depends on its
covariance alone: ``eigh`` runs LAPACK once per matrix, the clamp, determinant and square
root are element-wise, and the quaternion conversion is per matrix (below 1e-13 from
orthonormal, scipy's validated and unvalidated conversions give the same bits, see
:func:`~ratkf_cli.output.conventions.rotation_quat_xyzw`). So a reused row has the bits a
fresh decomposition would give; ``tests/output/test_ellipsoid_cache.py`` checks it.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.output import ellipsoids

__all__ = ["EllipsoidCache", "cannot_converge"]

#: The geometry of a row that is not decomposed (a non-finite row, never written).
_IDENTITY_XYZW = np.array([0.0, 0.0, 0.0, 1.0])

#: Row and column of each flat entry of a 3×3 matrix (row-major).
_ROW_OF_FLAT = np.repeat(np.arange(3), 3)
_COLUMN_OF_FLAT = np.tile(np.arange(3), 3)

#: Relative margin of :func:`cannot_converge`, far above the round-off of ``eigh`` and of
#: the bound itself (a few ``1e-16`` of the matrix norm).
_BOUND_MARGIN = 1e-8


def cannot_converge(
    positions_xyz: NDArray[np.float64],
    covariances: NDArray[np.float64],
    camera_center_w: NDArray[np.float64],
) -> NDArray[np.bool_]:
    """Landmarks that :func:`~ratkf_cli.output.ellipsoids.converged_mask` is sure to call
    not converged, found without an eigen-decomposition (they are never drawn, so the
    writer does not decompose them).

    The largest eigenvalue of a symmetric ``P`` is at least the variance along any
    direction ``u``: ``λmax ≥ uᵀ P u / uᵀ u``; here ``u`` is the ray from the camera (the
    depth variance, the largest one while a landmark has not converged). A row is
    reported when that bound, less a margin of ``1e-8 ‖P‖_F`` (which covers the round-off
    of ``eigh`` and of the bound), still exceeds ``(fraction · depth)²`` by a factor
    ``1 + 1e-8``: then ``√λmax`` as ``eigh`` computes it exceeds ``fraction · depth``
    too. A row with a non-finite value is never reported.

    Args:
        positions_xyz: ``(N, 3)`` landmark positions, world frame, m.
        covariances: ``(N, 3, 3)`` their covariances, m².
        camera_center_w: ``(3,)`` camera centre, world frame, m.

    Returns:
        ``(N,)`` bool, true where the landmark cannot be converged.
    """
    positions = np.asarray(positions_xyz, dtype=np.float64).reshape(-1, 3)
    cov = np.asarray(covariances, dtype=np.float64).reshape(-1, 3, 3)
    centre = np.asarray(camera_center_w, dtype=np.float64).reshape(3)
    flat = cov.reshape(-1, 9)
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        ray = positions - centre
        depth2 = np.einsum("ni,ni->n", ray, ray)
        # uᵀ P u / uᵀ u, as Σ (u_i u_j) P_ij: a 3-operand einsum costs 4x more
        outer = ray.take(_ROW_OF_FLAT, axis=1)
        outer *= ray.take(_COLUMN_OF_FLAT, axis=1)
        along = np.einsum("nk,nk->n", outer, flat) / depth2
        norm = np.sqrt(np.einsum("nk,nk->n", flat, flat))
        limit = ellipsoids.CONVERGED_SIGMA_FRACTION**2 * depth2
        return np.asarray(along - _BOUND_MARGIN * norm > limit * (1.0 + _BOUND_MARGIN), dtype=bool)


class EllipsoidCache:
    """The ellipsoid geometry of one map topic's latest map, for reuse by the next map.

    Memory: one map's worth of arrays (ids, covariances, geometry of the kept rows):
    ``~150`` bytes per landmark.

    Example::

        cache = EllipsoidCache()
        for table in maps:  # successive maps of one method
            keep = finite_landmark_mask(table)
            eigenvalues, quat_xyzw, sigma_max = cache.geometry(
                table.ids, table.covariances, keep
            )
    """

    __slots__ = ("_cov_bits", "_eigenvalues", "_ids", "_quat_xyzw", "_sigma_max")

    def __init__(self) -> None:
        """An empty cache: the first map is decomposed in full."""
        self._ids: NDArray[np.uint64] = np.zeros(0, dtype=np.uint64)
        self._cov_bits: NDArray[np.uint64] = np.zeros((0, 9), dtype=np.uint64)
        self._eigenvalues: NDArray[np.float64] = np.zeros((0, 3))
        self._quat_xyzw: NDArray[np.float64] = np.zeros((0, 4))
        self._sigma_max: NDArray[np.float64] = np.zeros(0)

    def __len__(self) -> int:
        """Rows held (the kept rows of the latest map)."""
        return int(self._ids.shape[0])

    def geometry(
        self,
        ids: NDArray[np.uint64],
        covariances: NDArray[np.float64],
        keep: NDArray[np.bool_],
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """The ellipsoid geometry of a map's kept rows; the map then replaces the cache.

        Equal bit for bit to :func:`~ratkf_cli.output.ellipsoids.ellipsoid_geometry` of
        ``covariances[keep]``, scattered into arrays of all ``N`` rows.

        Args:
            ids: ``(N,)`` landmark ids (any order; repeated ids are only decomposed more).
            covariances: ``(N, 3, 3)`` position covariances, m².
            keep: ``(N,)`` bool, the rows to decompose (the writer's finite rows).

        Returns:
            ``(eigenvalues, quat_xyzw, sigma_max)``: ``(N, 3)`` eigenvalues (m², ascending),
            ``(N, 4)`` quaternions ``x y z w`` and ``(N,)`` largest standard deviation (m);
            rows not kept hold ``0``, ``(0, 0, 0, 1)`` and ``0``. The caller owns them.
        """
        n = int(np.shape(ids)[0])
        idx = np.flatnonzero(keep)
        # take(): the same rows as fancy indexing, several times faster on (N, 9) rows
        kept_ids = np.asarray(ids, dtype=np.uint64).take(idx)
        cov = np.asarray(covariances, dtype=np.float64).reshape(n, 9).take(idx, axis=0)
        bits = cov.view(np.uint64)
        if self._ids.shape[0] == 0:
            eigenvalues, quat_xyzw, sigma_max = ellipsoids.ellipsoid_geometry(cov.reshape(-1, 3, 3))
        else:
            eigenvalues, quat_xyzw, sigma_max = self._reuse(kept_ids, cov, bits)
        self._store(kept_ids, bits, eigenvalues, quat_xyzw, sigma_max)
        if idx.shape[0] == n:  # copies: the cache keeps its own
            return eigenvalues.copy(), quat_xyzw.copy(), sigma_max.copy()
        return _scatter(n, idx, eigenvalues, quat_xyzw, sigma_max)

    # -- internals -------------------------------------------------------------------

    def _reuse(
        self, kept_ids: NDArray[np.uint64], cov: NDArray[np.float64], bits: NDArray[np.uint64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """The geometry of ``M`` kept rows: cached where id and covariance bits match, the
        others decomposed (``cov`` ``(M, 9)`` float64, ``bits`` its ``uint64`` view)."""
        pos = np.searchsorted(self._ids, kept_ids)
        np.minimum(pos, self._ids.shape[0] - 1, out=pos)  # an absent id: any row, no match
        same = self._ids.take(pos) == kept_ids
        same &= (self._cov_bits.take(pos, axis=0) == bits).all(axis=1)
        eigenvalues, quat_xyzw, sigma_max = (
            self._eigenvalues.take(pos, axis=0),
            self._quat_xyzw.take(pos, axis=0),
            self._sigma_max.take(pos),
        )
        rows = np.flatnonzero(~same)
        if rows.shape[0]:
            e, q, s = ellipsoids.ellipsoid_geometry(cov.take(rows, axis=0).reshape(-1, 3, 3))
            eigenvalues[rows], quat_xyzw[rows], sigma_max[rows] = e, q, s
        return eigenvalues, quat_xyzw, sigma_max

    def _store(
        self,
        kept_ids: NDArray[np.uint64],
        bits: NDArray[np.uint64],
        eigenvalues: NDArray[np.float64],
        quat_xyzw: NDArray[np.float64],
        sigma_max: NDArray[np.float64],
    ) -> None:
        """Hold the kept rows, sorted by id, for the next map."""
        if kept_ids.shape[0] > 1 and not (kept_ids[1:] >= kept_ids[:-1]).all():
            order = np.argsort(kept_ids, kind="stable")
            kept_ids, bits = kept_ids.take(order), bits.take(order, axis=0)
            eigenvalues, quat_xyzw, sigma_max = (
                eigenvalues.take(order, axis=0),
                quat_xyzw.take(order, axis=0),
                sigma_max.take(order),
            )
        self._ids = kept_ids
        self._cov_bits = bits
        self._eigenvalues = eigenvalues
        self._quat_xyzw = quat_xyzw
        self._sigma_max = sigma_max


def _scatter(
    n: int,
    idx: NDArray[np.intp],
    eigenvalues: NDArray[np.float64],
    quat_xyzw: NDArray[np.float64],
    sigma_max: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """The kept rows' geometry placed at rows ``idx`` of ``n``-row arrays (others: identity)."""
    all_eigenvalues = np.zeros((n, 3))
    all_quat = np.tile(_IDENTITY_XYZW, (n, 1))
    all_sigma = np.zeros(n)
    all_eigenvalues[idx], all_quat[idx], all_sigma[idx] = eigenvalues, quat_xyzw, sigma_max
    return all_eigenvalues, all_quat, all_sigma
