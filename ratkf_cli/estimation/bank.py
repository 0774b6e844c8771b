"""A bank of independent Cartesian landmark filters held as a structure of arrays."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.errors import ConfigError
from ratkf_cli.estimation.bank_inputs import as_ids, as_px, empty_batch, first_occurrences
from ratkf_cli.estimation.bank_storage import LandmarkStorage
from ratkf_cli.estimation.kernel import UPPER
from ratkf_cli.estimation.observation import CheckedPose, check_intrinsics, check_pose
from ratkf_cli.estimation.params import FilterParams
from ratkf_cli.estimation.records import (
    STATUS_DIVERGED,
    STATUS_LOST,
    STATUS_TRACKED,
    LandmarkTable,
    UpdateBatch,
)
from ratkf_cli.estimation.tails import (
    add_misfits,
    reported_covariances,
    tails_on,
    update_tails,
)
from ratkf_cli.geometry.pose import CameraPose

__all__ = ["METHODS", "LandmarkFilterBank"]

#: Methods of this module (all methods: :data:`ratkf_cli.estimation.METHODS`).
METHODS: tuple[str, ...] = ("ekf", "rational")

_INITIAL_CAPACITY = 256
#: The direct id → row table is kept while the largest id is below this many times the
#: number of landmarks (plus the initial capacity): at most 8 bytes × that per landmark.
_DENSE_FACTOR = 8


class LandmarkFilterBank(LandmarkStorage):
    """Independent 3-D point filters, one per track id, updated in vectorised batches.

    Each landmark is a Cartesian world point with a 3×3 covariance, initialised undelayed
    on the viewing ray of its first sighting (paper Section II) and updated with the plain
    EKF (``method="ekf"``) or the rational gain correction (``method="rational"``, paper
    eq. 11–15, plus a cheirality guard). State lives in a structure of arrays with
    capacity doubling; a sorted id index maps track ids to rows.

    Attributes:
        method: ``"ekf"`` or ``"rational"``.
        params: the :class:`FilterParams`.
    """

    #: Methods this class implements (subclasses implement the others).
    METHODS: tuple[str, ...] = ("ekf", "rational")
    #: Whether :meth:`add_misfits` records the tracker's misfits (``misfit_scaling``).
    USES_MISFIT = True
    #: Rows of the ``(rows, capacity)`` float state array (see :meth:`_allocate`).
    _STATE_ROWS = 16

    def __init__(self, method: str, params: FilterParams) -> None:
        """Empty bank; prefer :func:`~ratkf_cli.estimation.make_filter` (it checks ``params``)."""
        if method not in self.METHODS:
            raise ConfigError(f"unknown method {method!r} (known: {', '.join(self.METHODS)})")
        self.method = method
        self.params = params
        self._n = 0
        self._created_total = 0
        self._diverged_total = 0
        # the direct table maps id - _id_base to a row (see _index_dense, _rebuild_index)
        self._id_base = 0
        self._sorted_ids = np.empty(0, dtype=np.uint64)
        self._sorted_rows = np.empty(0, dtype=np.intp)
        # Track ids are usually small consecutive integers: then a direct id → row table
        # (−1 = unknown) answers a lookup with one take instead of a binary search per id.
        # Dropped for good when the ids become sparse (see _index_dense).
        self._row_of_id: NDArray[np.intp] | None = np.full(_INITIAL_CAPACITY, -1, np.intp)
        # (pose, check_pose(pose)) while initialize runs (see _pose_arrays)
        self._checked_pose: tuple[CameraPose, CheckedPose] | None = None
        self._allocate(_INITIAL_CAPACITY)

    # -- storage ---------------------------------------------------------------------

    def _index_dense(self, new_ids: NDArray[np.uint64], rows: NDArray[np.intp]) -> None:
        """Enter new ids into the direct table, or drop it when the ids are too sparse."""
        table = self._row_of_id
        if table is None:
            return
        base = self._id_base
        if int(new_ids.min()) < base:
            self._row_of_id = None  # an id below the table's base: the sorted index alone
            return
        hi = int(new_ids.max()) - base
        if hi >= _DENSE_FACTOR * (self._n + _INITIAL_CAPACITY):
            self._row_of_id = None  # sparse ids: the sorted index alone
            return
        if hi >= table.shape[0]:
            grown = np.full(max(2 * table.shape[0], hi + 1), -1, np.intp)
            grown[: table.shape[0]] = table
            table = self._row_of_id = grown
        table[new_ids - np.uint64(base)] = rows

    def _lookup(self, ids: NDArray[np.uint64]) -> tuple[NDArray[np.bool_], NDArray[np.intp]]:
        """``(known (M,) bool, rows (M,))``; ``rows`` is meaningless where not known."""
        n = self._n
        if n == 0:
            return np.zeros(ids.shape[0], dtype=bool), np.zeros(ids.shape[0], dtype=np.intp)
        table = self._row_of_id
        if table is not None:
            # mode="clip": ids beyond the table (or ≥ 2⁶³, negative as intp; ids below the
            # base wrap around to huge offsets) read an entry that is then discarded by the
            # range test.
            offsets = ids - np.uint64(self._id_base) if self._id_base else ids
            rows = table.take(offsets, mode="clip")
            known = rows >= 0
            known &= offsets < np.uint64(table.shape[0])
            return known, rows
        pos = np.minimum(self._sorted_ids.searchsorted(ids), n - 1)
        known = self._sorted_ids[pos] == ids
        return known, self._sorted_rows[pos]

    # -- public API ------------------------------------------------------------------

    def __len__(self) -> int:
        """Number of landmarks held: initialised and not retired (every status)."""
        return self._n

    @property
    def created_total(self) -> int:
        """Number of landmarks ever initialised, retired ones included."""
        return self._created_total

    @property
    def diverged_total(self) -> int:
        """Number of landmarks with ``STATUS_DIVERGED`` (a diverged landmark stays so)."""
        return self._diverged_total

    def initialize(
        self,
        ids: NDArray[np.uint64],
        z_px: NDArray[np.float64],
        raw_px: NDArray[np.floating],
        K: NDArray[np.float64],
        pose: CameraPose,
    ) -> int:
        """Create landmarks at their first sighting (undelayed initialisation).

        Each new landmark is put on the viewing ray of its undistorted pixel at depth
        (optical ``z``) ``init_depth_m`` = ``d0``, with a flat covariance:
        ``init_depth_sigma_m`` along the (unit) ray and, across it, the pixel noise and the
        pose covariance carried to the point (:func:`initial_ray_state`; about
        ``pixel_sigma_px · d0 / f`` at the image centre without pose covariance).
        ``sightings = 1``, ``updates = 0``, ``last_r = 1``, ``nis = 0``,
        ``first_stamp_ns = pose.stamp_ns``. The camera centre and optical
        axis are kept as the anchor for the "behind a camera that saw it" test.

        Args:
            ids: ``(M,)`` uint64 track ids; ids already present (or repeated in ``ids``)
                are ignored.
            z_px: ``(M, 2)`` undistorted pixels (ideal pinhole of ``K``).
            raw_px: ``(M, 2)`` raw (distorted) pixels, stored as ``first_uv``.
            K: ``(3, 3)`` intrinsics, pixels.
            pose: camera pose at the image.

        Returns:
            The number of landmarks created.

        Raises:
            ValueError: for mis-shaped or non-finite inputs.
        """
        # Long: undelayed initialisation, column by column into one contiguous slice of rows
        ids_a = as_ids(ids)
        m = ids_a.shape[0]
        z = as_px("z_px", z_px, m)
        raw = np.asarray(raw_px)
        if raw.shape != (m, 2):
            raise ValueError(f"raw_px must have shape ({m}, 2), got {raw.shape!r}")
        Kc = check_intrinsics(K)
        checked = check_pose(pose)
        R, t, _, _ = checked
        if m == 0:
            return 0
        keep, in_order = first_occurrences(ids_a)
        known, _ = self._lookup(ids_a if keep.shape[0] == m else ids_a[keep])
        if known.any():
            keep = keep[~known]
        k = keep.shape[0]
        if k == 0:
            return 0
        every = k == m
        new_ids = ids_a.copy() if every else ids_a[keep]
        z_new = z if every else z[keep]
        self._checked_pose = (pose, checked)
        try:
            x0, P0 = self._initial_state(z_new, Kc, pose)
        finally:
            self._checked_pose = None

        self._reserve(k)
        n = self._n
        new = slice(n, n + k)  # the new rows, contiguous: slice assignments
        rows = np.arange(n, n + k)
        self._ids[new] = new_ids
        self._xc[:, new] = x0.T
        self._Pc[:, new] = P0.reshape(k, 9)[:, UPPER].T
        self._status[new] = STATUS_TRACKED
        self._sightings[new] = 1
        self._updates[new] = 0
        self._first_stamp_ns[new] = int(pose.stamp_ns)
        self._first_uv[new] = raw if every else raw[keep]
        self._last_r[new] = 1.0
        self._nis[new] = 0.0
        self._res_sq[new], self._lam[new], self._drift_B[new] = 0.0, 1.0, 0.0
        self._misfit_sq[new], self._misfit_n[new] = 0.0, 0.0
        self._anchor_center_c[:, new] = t[:, None]
        a = R[:, 2]
        self._anchor_axis_c[:, new] = a[:, None]
        a0, a1, a2 = a.tolist()
        t0, t1, t2 = t.tolist()
        self._anchor_offset[new] = a0 * t0 + a1 * t1 + a2 * t2  # a·c
        self._on_created(rows, z_new, Kc, pose)
        self._n += k
        self._created_total += k

        self._index_dense(new_ids, rows)
        if in_order:  # new_ids is strictly increasing already
            sorted_new, sorted_rows = new_ids, rows
        else:
            order = np.argsort(new_ids, kind="stable")
            sorted_new, sorted_rows = new_ids[order], rows[order]
        if self._sorted_ids.shape[0] == 0 or sorted_new[0] > self._sorted_ids[-1]:
            self._sorted_ids = np.concatenate([self._sorted_ids, sorted_new])
            self._sorted_rows = np.concatenate([self._sorted_rows, sorted_rows])
        else:
            at = self._sorted_ids.searchsorted(sorted_new)
            self._sorted_ids = np.insert(self._sorted_ids, at, sorted_new)
            self._sorted_rows = np.insert(self._sorted_rows, at, sorted_rows)
        return int(k)

    def update(
        self,
        ids: NDArray[np.uint64],
        z_px: NDArray[np.float64],
        K: NDArray[np.float64],
        pose: CameraPose,
    ) -> UpdateBatch:
        """Update every observed landmark with status ``TRACKED`` in one vectorised step.

        Unknown ids and landmarks that are ``DIVERGED`` or ``LOST`` are ignored (a repeated
        id counts once). ``sightings`` grows by one for every known, non-diverged observed
        id. Landmarks whose update diverges (non-finite, behind the current camera or the
        anchor camera) become ``STATUS_DIVERGED`` and are never updated again.

        Args:
            ids: ``(M,)`` uint64 track ids.
            z_px: ``(M, 2)`` undistorted observed pixels.
            K: ``(3, 3)`` intrinsics, pixels.
            pose: camera pose at the image (``pose.covariance`` feeds the observation
                noise when present).

        Returns:
            One :class:`UpdateBatch` row per observed ``TRACKED`` landmark (applied, gated
            or diverged), in the order of ``ids``.

        Raises:
            ValueError: for mis-shaped or non-finite inputs.
        """
        # Long: the vectorised update; its fast path and the compaction share the row bookkeeping
        ids_a = as_ids(ids)
        m = ids_a.shape[0]
        z = as_px("z_px", z_px, m)
        keep, _ = first_occurrences(ids_a)
        # every id given is new to this image, known and TRACKED (the usual case): no
        # compaction, and ids_a is the id of every row
        every = keep.shape[0] == m
        known, rows = self._lookup(ids_a if every else ids_a[keep])
        if not known.all():
            keep, rows = keep[known], rows[known]
            every = False
        sightings = self._sightings.take(rows)
        status = self._status.take(rows)
        if STATUS_TRACKED != 0 or status.any():  # some LOST or DIVERGED (TRACKED is 0)
            seen = status != STATUS_DIVERGED
            self._sightings[rows[seen]] = sightings[seen] + 1
            tracked = status == STATUS_TRACKED
            keep, rows = keep[tracked], rows[tracked]
            sightings = sightings[tracked] + 1
            every = False
        else:
            sightings += 1
            self._sightings[rows] = sightings
        if rows.shape[0] == 0:
            check_intrinsics(K)
            check_pose(pose)
            return empty_batch()

        n_upd = None if self.params.gate_nis is None else self._updates.take(rows)
        prior = self._positions_covariances(rows) if tails_on(self.params) else None
        zk = z if every else z.take(keep, axis=0)
        res = self._step_store(rows, zk, K, pose, sightings, n_upd)
        if res.applied.all():
            if n_upd is None:
                self._updates[rows] += 1
            else:
                self._updates[rows] = n_upd + 1
            self._last_r[rows] = res.r
            self._nis[rows] = res.nis
        else:
            applied_rows = rows[res.applied]
            self._updates[applied_rows] += 1
            self._last_r[applied_rows] = res.r[res.applied]
            self._nis[applied_rows] = res.nis[res.applied]
        sigma_depth = update_tails(self, rows, res, (zk, K, pose), prior, sightings)
        diverged = int(np.count_nonzero(res.diverged))
        if diverged:
            self._status[rows[res.diverged]] = STATUS_DIVERGED
            self._diverged_total += diverged
        return UpdateBatch(
            landmark_ids=ids_a.copy() if every else self._ids.take(rows),
            innovation=res.innovation,
            nis=res.nis,
            r_dims=res.r_dims,
            r=res.r,
            depth_before=res.depth_before,
            depth_after=res.depth_after,
            sigma_depth=sigma_depth,
            flags=res.flags,
        )

    def add_misfits(self, ids: NDArray[np.uint64], misfit: NDArray[np.floating]) -> None:
        """Record the tracker's misfit of these sightings, before their :meth:`update`
        (read with ``params.misfit_scaling``: :func:`~ratkf_cli.estimation.tails.misfit_factor`).

        Args:
            ids: ``(M,)`` uint64 track ids (unknown, not ``TRACKED``: ignored).
            misfit: ``(M,)`` :attr:`~ratkf_cli.tracking.TrackFrame.misfit` (NaN: ignored).
        """
        if self.USES_MISFIT:
            add_misfits(self, ids, misfit)

    def mark_lost(self, ids: NDArray[np.uint64]) -> None:
        """The tracker dropped these tracks: ``TRACKED`` → ``LOST`` (others unchanged).

        Args:
            ids: ``(M,)`` uint64 track ids; unknown ids are ignored.
        """
        ids_a = as_ids(ids)
        if ids_a.shape[0] == 0:
            return
        known, rows = self._lookup(ids_a)
        rows = rows[known]
        rows = rows[self._status.take(rows) == STATUS_TRACKED]
        self._status[rows] = STATUS_LOST

    def retire(self, ids: NDArray[np.uint64]) -> LandmarkTable:
        """The tracker ended these tracks: mark them lost and take them out of the bank.

        A retired landmark is never updated again (track ids are unique in a run), so its
        row is final: it is returned and its storage freed, which keeps the bank's memory
        and per-image cost bounded by the landmarks still tracked, however long the log.
        ``TRACKED`` landmarks become ``LOST`` first (as :meth:`mark_lost`); ``DIVERGED``
        ones stay so. :attr:`diverged_total` and :attr:`created_total` keep counting them.

        Args:
            ids: ``(M,)`` uint64 track ids; unknown (or already retired) ids are ignored.

        Returns:
            The retired landmarks' final state, in the order of ``ids`` (each id once).
        """
        ids_a = as_ids(ids)
        if ids_a.shape[0]:
            keep, _ = first_occurrences(ids_a)
            ids_a = ids_a[keep]
        known, rows = self._lookup(ids_a)
        rows = rows[known]
        if rows.shape[0] == 0:
            return self.table(np.empty(0, dtype=np.uint64))
        self._status[rows[self._status.take(rows) == STATUS_TRACKED]] = STATUS_LOST
        retired = self._rows_table(rows)  # = self.table(ids_a[known]), without a lookup
        alive = np.ones(self._n, dtype=bool)
        alive[rows] = False
        self._compact(np.flatnonzero(alive))
        return retired

    def _compact(self, kept: NDArray[np.intp]) -> None:
        """Keep only ``kept`` rows (ascending), moved to the front; rebuild the id index."""
        k = kept.shape[0]
        self._state[:, :k] = self._state.take(kept, axis=1)
        for name in (
            "_ids",
            "_status",
            "_sightings",
            "_updates",
            "_first_stamp_ns",
            "_first_uv",
            "_last_r",
            "_nis",
            *("_res_sq", "_lam", "_drift_B", "_misfit_sq", "_misfit_n"),
        ):
            arr = getattr(self, name)
            arr[:k] = arr.take(kept, axis=0)
        self._compact_rows(kept)
        self._n = k
        ids = self._ids[:k]
        every_row = np.arange(k)
        if k < 2 or bool((ids[1:] > ids[:-1]).all()):  # rows in id order (the usual case)
            self._sorted_ids, self._sorted_rows = ids.copy(), every_row
        else:
            order = np.argsort(ids, kind="stable")
            self._sorted_ids = ids[order]
            self._sorted_rows = order.astype(np.intp)
        # the direct table again, from the smallest id held (ids grow over a run)
        self._id_base = int(self._sorted_ids[0]) if k else 0
        self._row_of_id = np.full(_INITIAL_CAPACITY, -1, np.intp)
        if k:
            self._index_dense(ids, every_row)

    def _compact_rows(self, kept: NDArray[np.intp]) -> None:
        """Compact a method's own per-landmark storage like :meth:`_compact` (nothing here)."""

    def table(self, ids: NDArray[np.uint64] | None = None) -> LandmarkTable:
        """A copy of the landmarks' state.

        Args:
            ids: ``(M,)`` uint64 track ids, rows returned in this order; ``None`` = every
                landmark, ordered by id.

        Returns:
            A :class:`LandmarkTable` of copied arrays.

        Raises:
            KeyError: when an id is unknown.
        """
        if ids is None:
            rows = self._sorted_rows
        else:
            ids_a = as_ids(ids)
            known, rows = self._lookup(ids_a)
            if not known.all():
                missing = ids_a[~known][:5].tolist()
                raise KeyError(f"unknown landmark ids {missing!r}")
        return self._rows_table(rows)

    def _rows_table(self, rows: NDArray[np.intp]) -> LandmarkTable:
        """A copy of the landmarks' state at ``rows`` (``(M,)``, in this order)."""
        positions, covariances = self._positions_covariances(rows)
        covariances = reported_covariances(self, rows, covariances)
        return LandmarkTable(  # (ndarray.take: faster than fancy indexing)
            ids=self._ids.take(rows),
            positions_xyz=positions,
            covariances=covariances,
            status=self._status.take(rows),
            sightings=self._sightings.take(rows),
            updates=self._updates.take(rows),
            first_stamp_ns=self._first_stamp_ns.take(rows),
            first_uv=self._first_uv.take(rows, axis=0),
            last_r=self._last_r.take(rows),
            nis=self._nis.take(rows),
        )

    def frame_tables(
        self, changed: NDArray[np.uint64], every: bool
    ) -> tuple[LandmarkTable, LandmarkTable | None]:
        """``(table(changed), table() if every else None)`` of one image: with ``every``,
        ``changed`` (``(M,)`` known ids, ascending) is taken from the full table (the same
        rows: their state is read and converted once)."""
        if not every:
            return self.table(changed), None
        active = self.table()
        return active.take(active.ids.searchsorted(changed)), active

    def final_table(self) -> LandmarkTable:
        """Every landmark's state for the final map, after the last image (ordered by id):
        :meth:`table`, for a bank that may leave an intermediate table incomplete."""
        return self.table()
