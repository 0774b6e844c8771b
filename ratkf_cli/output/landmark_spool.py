"""Retired landmarks kept on disk, for the final map, instead of in memory.

A landmark whose track has ended never changes again: ``ratkf run`` writes it once on
``/ratkf/<m>/retired`` and appends its row here. The final map (and any ``--map-every``
snapshot) reads the rows back in bounded parts, so a run's memory does not grow with the
number of landmarks of the log: an hour-long log holds about a million retired landmarks
per method, 145 bytes each on disk (page cache, not the process's resident memory).

Rows are stored as one fixed-size numpy record each, every field at full precision, so
a row read back has the bits it was appended with.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from ratkf_cli.estimation.records import LandmarkTable
from ratkf_cli.output.record_spool import RecordSpool

__all__ = ["LandmarkSpool"]

_RECORD = np.dtype(
    [
        ("id", "<u8"),
        ("position", "<f8", (3,)),
        ("covariance", "<f8", (9,)),
        ("status", "u1"),
        ("sightings", "<u4"),
        ("updates", "<u4"),
        ("first_stamp_ns", "<i8"),
        ("first_uv", "<f4", (2,)),
        ("last_r", "<f8"),
        ("nis", "<f8"),
    ]
)


class LandmarkSpool:
    """An append-only store of landmark rows in an anonymous temporary file.

    The file is deleted when the spool is closed (or the process ends).

    Example::

        with LandmarkSpool(directory) as spool:
            spool.append(bank.retire(lost_ids))
            for part in spool.parts(len(spool), rows=10_000):
                ...  # a LandmarkTable of at most 10 000 rows
    """

    def __init__(self, directory: Path | None = None) -> None:
        """Open an empty spool.

        Args:
            directory: where the temporary file lives (``None``: the system's temporary
                directory); the output's directory keeps it on the output's disk.

        Raises:
            OSError: the temporary file cannot be created.
        """
        self._spool = RecordSpool(_RECORD, "retired", directory)

    def __len__(self) -> int:
        """Rows appended so far."""
        return len(self._spool)

    def __enter__(self) -> LandmarkSpool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Delete the file; calling it again does nothing."""
        self._spool.close()

    def append(self, table: LandmarkTable) -> None:
        """Append every row of ``table`` (at the end of the file).

        Raises:
            OSError: the write fails (e.g. a full disk).
        """
        n = len(table)
        rec = np.empty(n, dtype=_RECORD)
        rec["id"] = table.ids
        rec["position"] = table.positions_xyz
        rec["covariance"] = table.covariances.reshape(n, 9)
        rec["status"] = table.status
        rec["sightings"] = table.sightings
        rec["updates"] = table.updates
        rec["first_stamp_ns"] = table.first_stamp_ns
        rec["first_uv"] = table.first_uv
        rec["last_r"] = table.last_r
        rec["nis"] = table.nis
        self._spool.append(rec)

    def parts(self, count: int, rows: int) -> Iterator[LandmarkTable]:
        """The first ``count`` rows in append order, as tables of at most ``rows`` rows.

        Appending while iterating is allowed (rows after ``count`` are not read).

        Raises:
            ValueError: ``count`` exceeds the rows appended, or ``rows < 1``.
            OSError: the read fails.
        """
        if not 0 <= count <= len(self._spool):
            raise ValueError(f"count {count} outside 0..{len(self._spool)}")
        if rows < 1:
            raise ValueError(f"rows must be at least 1, got {rows}")
        for rec in self._spool.parts(count, rows):
            yield _table(rec)


def _table(rec: np.ndarray) -> LandmarkTable:
    n = rec.shape[0]
    return LandmarkTable(
        ids=rec["id"].copy(),
        positions_xyz=rec["position"].copy(),
        covariances=rec["covariance"].reshape(n, 3, 3).copy(),
        status=rec["status"].copy(),
        sightings=rec["sightings"].copy(),
        updates=rec["updates"].copy(),
        first_stamp_ns=rec["first_stamp_ns"].copy(),
        first_uv=rec["first_uv"].copy(),
        last_r=rec["last_r"].copy(),
        nis=rec["nis"].copy(),
    )
