"""Which landmarks go on which topic, and when: output linear in the log's length.

Each landmark's final estimate is written a bounded number of times, however long the log:

- ``/ratkf/<m>/retired``: at each image, the landmarks whose track ended there (each
  landmark at most once over the run);
- ``/ratkf/<m>/cloud``: the same landmarks' points; the last image's cloud also holds the
  landmarks still tracked at the end, so the run's cloud messages together hold the final
  map, each landmark once (Foxglove accumulates them with a decay time);
- ``/ratkf/<m>/ellipsoids``: the still-tracked landmarks whose estimate has converged
  (:func:`ratkf_cli.output.ellipsoids.converged_mask`), replacing the previous message's, at most
  :data:`ELLIPSOID_RATE_HZ` times per second of log time (:func:`ellipsoids_due`) and at
  the last image;
- ``/ratkf/<m>/map``: the final map after the last image, in parts of at most
  :data:`MAP_PART_LANDMARKS` landmarks with the same log time; with ``--map-every N``
  also a snapshot of every landmark so far every ``N`` images (split the same way).

Retired landmarks leave the filter bank (:meth:`LandmarkFilterBank.retire`) and wait in a
:class:`~ratkf_cli.output.landmark_spool.LandmarkSpool` on disk for the maps, so memory and
per-image cost stay bounded by the landmarks being tracked.
"""

from __future__ import annotations

import contextlib
import itertools
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ratkf_cli.errors import write_failed
from ratkf_cli.estimation.records import LandmarkTable
from ratkf_cli.output.landmark_spool import LandmarkSpool

__all__ = [
    "ELLIPSOID_RATE_HZ",
    "MAP_PART_LANDMARKS",
    "MapSnapshot",
    "MethodPublication",
    "concat_tables",
    "ellipsoids_due",
]

#: Landmarks per ``/ratkf/<m>/map`` message at most (about 1.5 MB of CDR).
MAP_PART_LANDMARKS = 10_000

#: Ellipsoid messages per second of log time at most (a display rate: each message costs
#: an eigen-decomposition per drawn landmark, and the tracked landmarks change little in
#: 0.2 s).
ELLIPSOID_RATE_HZ = 5.0


def ellipsoids_due(stamp_ns: int, last_ns: int | None) -> bool:
    """Whether the image at ``stamp_ns`` gets ellipsoids, the previous ellipsoids having
    been written at ``last_ns`` (``None``: none yet): at least ``1 / ELLIPSOID_RATE_HZ`` s
    later (images closer than that get none; the last image always gets them)."""
    return last_ns is None or stamp_ns - last_ns >= round(1e9 / ELLIPSOID_RATE_HZ)


def concat_tables(tables: list[LandmarkTable]) -> LandmarkTable:
    """The rows of ``tables`` one after the other (at least one table)."""
    if len(tables) == 1:
        return tables[0]
    return LandmarkTable(
        *(np.concatenate([getattr(t, f) for t in tables]) for f in LandmarkTable.__slots__)
    )


def _rows(table: LandmarkTable, part: slice) -> LandmarkTable:
    return LandmarkTable(*(getattr(table, f)[part] for f in LandmarkTable.__slots__))


@dataclass(frozen=True, slots=True, eq=False)
class MapSnapshot:
    """Every landmark of one method at one image: the first ``retired`` rows of the
    spool, then ``active`` (the landmarks held by the bank then, a copy)."""

    retired: int
    active: LandmarkTable


class MethodPublication:
    """One method's retired landmarks (spooled) and the map parts built from them."""

    def __init__(self, output: Path) -> None:
        """Args: output: the run's output file. The spool's temporary file lives in its
        directory, on its disk, so a spool that cannot be written or read fails as a write
        of ``output`` (:class:`~ratkf_cli.errors.LogWriteError`: a full disk is one error,
        not a traceback)."""
        self._output = output
        with self._spool_errors("creating the retired landmarks' spool"):
            self.spool = LandmarkSpool(output.parent)

    def close(self) -> None:
        """Delete the spool."""
        self.spool.close()

    def retire(self, retired: LandmarkTable) -> None:
        """Keep the landmarks retired at this image for the maps to come.

        Raises:
            LogWriteError: the spool cannot be written (e.g. a full disk).
        """
        with self._spool_errors("retired landmarks' spool"):
            self.spool.append(retired)

    def snapshot(self, active: LandmarkTable) -> MapSnapshot:
        """Every landmark so far, given the bank's current landmarks."""
        return MapSnapshot(len(self.spool), active)

    def map_parts(self, snapshot: MapSnapshot, rows: int | None = None) -> Iterator[LandmarkTable]:
        """The snapshot's landmarks as tables of ``rows`` (default
        :data:`MAP_PART_LANDMARKS`) rows, the last one fewer, and at least one table (maybe
        empty): retired ones in retirement order, then the active ones by id.

        Raises:
            LogWriteError: the spool cannot be read.
        """
        rows = MAP_PART_LANDMARKS if rows is None else rows
        pending: list[LandmarkTable] = []
        held = 0
        pieces = itertools.chain(self.spool.parts(snapshot.retired, rows), [snapshot.active])
        with self._spool_errors("reading the retired landmarks' spool"):
            for piece in pieces:
                while len(piece):
                    take = min(rows - held, len(piece))
                    pending.append(_rows(piece, slice(0, take)))
                    piece = _rows(piece, slice(take, None))
                    held += take
                    if held == rows:
                        yield concat_tables(pending)
                        pending, held = [], 0
        if pending or snapshot.retired + len(snapshot.active) == 0:
            yield concat_tables(pending or [snapshot.active])

    @contextlib.contextmanager
    def _spool_errors(self, what: str) -> Iterator[None]:
        """An ``OSError`` of the spool as a write error of the output."""
        try:
            yield
        except OSError as err:
            raise write_failed(self._output, what, err) from err
