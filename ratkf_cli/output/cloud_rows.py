"""Cloud points made once per landmark table, coloured later for any camera.

A cloud point's colour says whether the landmark has converged *as seen from the camera
of the message's image* (:func:`~ratkf_cli.output.ellipsoids.converged_mask`); everything
else in it (position, id, σ, status colour) depends on the landmark alone. So the points
of a table are made once (:func:`cloud_rows`: the finite rows, the largest eigenvalue of
each covariance) and given their opacity per message (:meth:`CloudRows.data`).

:class:`CloudSpool` keeps the rows of the retired landmarks on disk, in retirement order,
so that a ``/ratkf/<m>/map_cloud`` of every landmark so far reads them back and colours
them instead of decomposing every covariance again: its cost no longer grows with an
eigen-decomposition per landmark of the log so far. The bytes are those of
:func:`~ratkf_cli.output.cloud.cloud_points` of the same rows (the same element-wise
operations on the same values; ``tests/output/test_cloud_rows.py``).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.estimation.records import LandmarkTable
from ratkf_cli.output.cloud import CLOUD_DTYPE, cloud_alpha, cloud_records
from ratkf_cli.output.ellipsoids import converged_mask
from ratkf_cli.output.finite_rows import finite_landmark_mask
from ratkf_cli.output.record_spool import RecordSpool

__all__ = ["CloudRows", "CloudSpool", "cloud_rows"]

#: One spooled point: the point's bytes as written (alpha 0), its float64 position and σ
#: (the point as raw bytes: a structured copy would not carry its pad bytes).
_POINT = CLOUD_DTYPE.itemsize
_RECORD = np.dtype([("point", "u1", (_POINT,)), ("position", "<f8", (3,)), ("sigma", "<f8")])


@dataclass(frozen=True, slots=True, eq=False)
class CloudRows:
    """The cloud points of a table's writable rows, before their opacity.

    Attributes:
        points: ``(P,)`` contiguous :data:`~ratkf_cli.output.CLOUD_DTYPE` records; ``rgba``
            holds the status colour with alpha 0.
        positions_xyz: ``(P, 3)`` float64 positions of the points, world frame, m.
        sigma_max: ``(P,)`` float64 square root of the largest covariance eigenvalue, m.
        dropped: rows of the table left out (a value not finite, in float64 or float32).
    """

    points: NDArray[np.void]
    positions_xyz: NDArray[np.float64]
    sigma_max: NDArray[np.float64]
    dropped: int

    def data(self, camera_center_w: NDArray[np.float64]) -> NDArray[np.uint8]:
        """``(28 P,)`` point bytes, opaque where converged as seen from the camera at
        ``camera_center_w`` (``(3,)`` world frame, m), faded elsewhere."""
        converged = converged_mask(self.positions_xyz, self.sigma_max, camera_center_w)
        data = self.points.view(np.uint8).copy()  # bytes: the pad bytes too
        points = data.view(CLOUD_DTYPE)
        points["rgba"] |= cloud_alpha(converged)
        return data


def cloud_rows(table: LandmarkTable, keep: NDArray[np.bool_] | None = None) -> CloudRows:
    """The :class:`CloudRows` of ``table``'s finite rows (one ``eigvalsh`` per row);
    ``keep``: their :func:`finite_landmark_mask` when the caller has it already."""
    if keep is None:
        keep = finite_landmark_mask(table)
    idx = np.flatnonzero(keep)
    sigma_max = np.zeros(len(table))
    if idx.size:  # the largest eigenvalue alone (no eigenvectors: a cheaper LAPACK call)
        cov = table.covariances.take(idx, axis=0)
        largest = np.linalg.eigvalsh(0.5 * (cov + cov.transpose(0, 2, 1)))[:, 2]
        sigma_max[idx] = np.sqrt(np.clip(largest, 0.0, None))
    points, kept = cloud_records(table, keep, sigma_max)
    return CloudRows(
        points=points,
        positions_xyz=table.positions_xyz.take(kept, axis=0),
        sigma_max=sigma_max.take(kept),
        dropped=len(table) - int(kept.size),
    )


class CloudSpool:
    """The :class:`CloudRows` of a method's retired landmarks, appended in retirement
    order to an anonymous temporary file (60 bytes a point; deleted by :meth:`close`)."""

    def __init__(self, directory: Path | None = None) -> None:
        """Open an empty spool in ``directory`` (``None``: the system's temporary one).

        Raises:
            OSError: the temporary file cannot be created.
        """
        self._spool = RecordSpool(_RECORD, "cloud", directory)
        self._dropped = 0

    def __len__(self) -> int:
        """Points appended so far."""
        return len(self._spool)

    @property
    def dropped(self) -> int:
        """Rows left out of the appended rows so far (not finite)."""
        return self._dropped

    def close(self) -> None:
        """Delete the file; calling it again does nothing."""
        self._spool.close()

    def append(self, rows: CloudRows) -> None:
        """Append the points of ``rows`` (and count its rows left out).

        Raises:
            OSError: the write fails (e.g. a full disk).
        """
        self._dropped += rows.dropped
        n = rows.points.shape[0]
        rec = np.empty(n, dtype=_RECORD)
        rec["point"] = rows.points.view(np.uint8).reshape(n, _POINT)
        rec["position"] = rows.positions_xyz
        rec["sigma"] = rows.sigma_max
        self._spool.append(rec)

    def parts(self, points: int) -> Iterator[CloudRows]:
        """Every appended point, as :class:`CloudRows` of at most ``points`` points each
        (``dropped`` 0: see :attr:`dropped`).

        Raises:
            OSError: the read fails.
        """
        for rec in self._spool.parts(len(self._spool), points):
            records = np.ascontiguousarray(rec["point"]).reshape(-1).view(CLOUD_DTYPE)
            yield CloudRows(records, rec["position"].copy(), rec["sigma"].copy(), 0)
