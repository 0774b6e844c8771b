"""The storage of a landmark bank: a structure of arrays, gathered into kernel blocks.

:class:`LandmarkStorage` holds every per-landmark array of a bank (state, covariance and
anchor as component rows of one float array; ids, status, counters) with capacity
doubling, gathers the rows of the landmarks an image observes into a
:class:`~ratkf_cli.estimation.kernel.LandmarkBlock`, runs the method's kernel on it
(:func:`~ratkf_cli.estimation.kernel.run_kernel`) and scatters the new state back. The
one hook a method overrides for its update is :meth:`LandmarkStorage._step_store` (only
``pf`` does: its particles are its own rows); a method whose kernel fits the block only
names it in ``_KERNELS``. Ids, statuses and the public interface are those of
:class:`~ratkf_cli.estimation.bank.LandmarkFilterBank`.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.estimation.kernel import (
    FULL,
    UPPER,
    Camera,
    Kernel,
    LandmarkBlock,
    StepDiagnostics,
    run_kernel,
)
from ratkf_cli.estimation.noise import pixel_variance, shared_ray_state
from ratkf_cli.estimation.observation import CheckedPose, check_pose
from ratkf_cli.estimation.params import FilterParams
from ratkf_cli.estimation.records import FLAG_CORRECTED, FLAG_GATED, FrameCounts, UpdateBatch
from ratkf_cli.estimation.scratch import scratch
from ratkf_cli.estimation.update import CartesianKernel
from ratkf_cli.geometry.pose import CameraPose

__all__ = ["LandmarkStorage"]


class LandmarkStorage:
    """Per-landmark arrays of a bank and the gather / kernel / scatter of one update.

    Attributes:
        method: the estimation method.
        params: the :class:`FilterParams`.
    """

    #: The kernel of each method of the class (a subclass names its own).
    _KERNELS: ClassVar[dict[str, Kernel]] = {
        "ekf": CartesianKernel(rational=False),
        "rational": CartesianKernel(rational=True),
    }
    #: Rows of the ``(rows, capacity)`` float state array (see :meth:`_allocate`).
    _STATE_ROWS = 16
    #: State rows of the anchor rotation (row ``3 k + j`` = ``R0[k, j]``), when kept.
    _ROTATION_ROWS: ClassVar[slice | None] = None

    method: str
    params: FilterParams
    _n: int
    _diverged_total: int
    # (pose, check_pose(pose)) while initialize runs (see _pose_arrays)
    _checked_pose: tuple[CameraPose, CheckedPose] | None

    def _allocate(self, capacity: int) -> None:
        """(Re)allocate every per-landmark array with ``capacity`` rows, keeping the data."""
        n = self._n
        first = not hasattr(self, "_ids")

        def grow(old: NDArray[Any] | None, shape: tuple[int, ...], dtype: type) -> NDArray[Any]:
            arr: NDArray[Any] = np.zeros((capacity, *shape), dtype=dtype)
            if old is not None:
                arr[:n] = old[:n]
            return arr

        def grow_rows(old: NDArray[Any] | None, rows: int) -> NDArray[Any]:
            arr: NDArray[Any] = np.zeros((rows, capacity))
            if old is not None:
                arr[:, :n] = old[:, :n]
            return arr

        # Positions, covariances and anchors are component rows of one (rows, capacity)
        # array, the layout of the element-wise update: a batch is gathered with one 2-D
        # take per run of rows and scattered with 1-D puts. Rows (see _STATE_ROWS):
        # 0-2 x, 3-8 the covariance's upper triangle (every method keeps P symmetric:
        # :meth:`_get_P`, :meth:`_set_P`), 9-11 the anchor camera's optical axis a, 12 the
        # anchor offset a·c (the anchor depth of X is a·X − a·c), 13-15 the anchor centre c,
        # then the rows of a subclass. ``_x``, ``_anchor_center`` and ``_anchor_axis`` are
        # (capacity, 3) views of the same memory.
        self._state: NDArray[np.float64] = grow_rows(
            None if first else self._state, self._STATE_ROWS
        )
        st = self._state
        self._xc: NDArray[np.float64] = st[0:3]
        self._Pc: NDArray[np.float64] = st[3:9]
        self._anchor_axis_c: NDArray[np.float64] = st[9:12]
        self._anchor_offset: NDArray[np.float64] = st[12]
        self._anchor_center_c: NDArray[np.float64] = st[13:16]
        self._x: NDArray[np.float64] = self._xc.T
        self._anchor_center: NDArray[np.float64] = self._anchor_center_c.T
        self._anchor_axis: NDArray[np.float64] = self._anchor_axis_c.T
        self._ids: NDArray[np.uint64] = grow(None if first else self._ids, (), np.uint64)
        self._status: NDArray[np.uint8] = grow(None if first else self._status, (), np.uint8)
        self._sightings: NDArray[np.uint32] = grow(
            None if first else self._sightings, (), np.uint32
        )
        self._updates: NDArray[np.uint32] = grow(None if first else self._updates, (), np.uint32)
        self._first_stamp_ns: NDArray[np.int64] = grow(
            None if first else self._first_stamp_ns, (), np.int64
        )
        self._first_uv: NDArray[np.float32] = grow(
            None if first else self._first_uv, (2,), np.float32
        )
        self._last_r: NDArray[np.float64] = grow(None if first else self._last_r, (), np.float64)
        self._nis: NDArray[np.float64] = grow(None if first else self._nis, (), np.float64)
        # residual variance factor (noise.variance_factor): the sum of the white-noise
        # residuals of the applied updates, and the factor λ ≥ 1 the covariance is read with
        self._res_sq: NDArray[np.float64] = grow(None if first else self._res_sq, (), np.float64)
        self._lam: NDArray[np.float64] = grow(None if first else self._lam, (), np.float64)
        # drift sensitivity B = ∂X̂/∂v (noise.drift_sensitivity_step), m per (px / image)
        self._drift_B: NDArray[np.float64] = grow(
            None if first else self._drift_B, (3, 2), np.float64
        )
        # tracker misfit (tails.misfit_factor): the sum of the squared misfits of the
        # sightings, and how many sightings had one
        self._misfit_sq: NDArray[np.float64] = grow(
            None if first else self._misfit_sq, (), np.float64
        )
        self._misfit_n: NDArray[np.float64] = grow(
            None if first else self._misfit_n, (), np.float64
        )

    def _get_P(self, rows: NDArray[np.intp]) -> NDArray[np.float64]:
        """``(M, 3, 3)`` copy of the stored covariances of ``rows`` (symmetric)."""
        # C-contiguous, like the (M, 3, 3) stacks the methods' matmuls were written for
        upper = self._Pc.take(rows, axis=1)
        return np.ascontiguousarray(upper[FULL].T).reshape(-1, 3, 3)

    def _set_P(self, rows: NDArray[np.intp], P: NDArray[np.float64]) -> None:
        """Store ``(M, 3, 3)`` symmetric covariances (their upper triangle) into ``rows``."""
        self._Pc[:, rows] = np.asarray(P, dtype=np.float64).reshape(-1, 9)[:, UPPER].T

    def _reserve(self, extra: int) -> None:
        need = self._n + extra
        capacity = self._ids.shape[0]
        if need > capacity:
            while capacity < need:
                capacity *= 2
            self._allocate(capacity)

    # -- method hooks (overridden by the other methods' banks) ------------------------

    def _pose_arrays(self, pose: CameraPose) -> CheckedPose:
        """:func:`check_pose` of ``pose``; the result of :meth:`initialize`'s own check."""
        checked = self._checked_pose
        if checked is not None and checked[0] is pose:
            return checked[1]
        return check_pose(pose)

    def _initial_state(
        self, z: NDArray[np.float64], K: NDArray[np.float64], pose: CameraPose
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """State and covariance of new landmarks (:func:`initial_ray_state`, read-only).

        Shared with the other banks given the same image and parameters
        (:func:`~ratkf_cli.estimation.noise.shared_ray_state`).
        """
        R, t, cov, pivot = self._pose_arrays(pose)
        x0, P0, _ = shared_ray_state(z, K, R, t, cov, pivot, self.params)
        return x0, P0

    def _on_created(
        self,
        rows: NDArray[np.intp],
        z: NDArray[np.float64],
        K: NDArray[np.float64],
        pose: CameraPose,
    ) -> None:
        """Fill a method's own per-landmark storage for new ``rows`` (nothing here)."""

    def _step_store(
        self,
        rows: NDArray[np.intp],
        z: NDArray[np.float64],
        K: NDArray[np.float64],
        pose: CameraPose,
        sightings: NDArray[np.uint32] | None = None,
        n_updates: NDArray[np.uint32] | None = None,
    ) -> StepDiagnostics:
        """Update the landmarks in ``rows`` with one image and store their new state.

        Gathers the rows into a :class:`LandmarkBlock` (one 2-D take), runs the method's
        kernel (``_KERNELS``) and scatters the new state and covariance (1-D puts).

        Args:
            rows: ``(M,)`` rows of ``TRACKED`` landmarks.
            z: ``(M, 2)`` undistorted observed pixels.
            K: ``(3, 3)`` intrinsics, pixels.
            pose: camera pose at the image.
            sightings: ``(M,)`` the already gathered ``_sightings[rows]`` (or ``None``).
            n_updates: ``(M,)`` the already gathered ``_updates[rows]`` (or ``None``).

        Returns:
            The step's diagnostics (``applied``, ``diverged``, ``r``, ``nis``, ...).
        """
        camera = Camera.of(K, pose)
        M = rows.shape[0]
        S = self._STATE_ROWS
        g = scratch("bank-gather", S + 3, M)
        self._state.take(rows, axis=1, out=g[0:S], mode="clip")
        g[S : S + 2] = z.T
        var_px, n_updates = self._gather_noise(rows, g[S + 2], sightings, n_updates)
        rot = self._ROTATION_ROWS
        block = LandmarkBlock(
            state=g[0:3],
            cov=g[3:9],
            z=g[S : S + 2],
            n_updates=n_updates,
            pixel_var=var_px,
            anchor_axis=g[9:12],
            anchor_offset=g[12],
            anchor_center=g[13:16],
            anchor_rotation=None if rot is None else g[rot],
        )
        out = scratch("bank-store", 9, M)
        kernel = self._KERNELS[self.method]
        res = run_kernel(kernel, block, camera, self.params, out[0:3], out[3:9])
        self._scatter_components(rows, out)
        return res

    def _gather_noise(
        self,
        rows: NDArray[np.intp],
        var_out: NDArray[np.float64],
        sightings: NDArray[np.uint32] | None,
        n_updates: NDArray[np.uint32] | None,
    ) -> tuple[NDArray[np.float64] | None, NDArray[np.uint32] | None]:
        """Per-landmark pixel variance (into ``var_out``, or ``None``) and updates so far."""
        var_px = None
        if float(self.params.tracker_drift_px) != 0.0:
            if sightings is None:
                sightings = self._sightings.take(rows)
            np.subtract(sightings, 1, out=var_out)  # images since the first sighting
            var_px = pixel_variance(self.params, var_out, out=var_out)
        if self.params.gate_nis is None:
            n_updates = None
        elif n_updates is None:
            n_updates = self._updates.take(rows)
        return var_px, n_updates

    def _scatter_components(self, rows: NDArray[np.intp], out: NDArray[np.float64]) -> None:
        """Store ``out`` (``(9, M)``: 3 state rows, 6 upper-triangle rows) into ``rows``."""
        for k in range(3):
            self._xc[k][rows] = out[k]
        for k in range(6):
            self._Pc[k][rows] = out[3 + k]

    def _positions_covariances(
        self, rows: NDArray[np.intp]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """World positions ``(M, 3)`` and their covariances ``(M, 3, 3)`` of ``rows``."""
        return self._x.take(rows, axis=0), self._get_P(rows)

    def frame_counts(self, batch: UpdateBatch, tracked: int, initialized: int) -> FrameCounts:
        """Per-image counts for ``FrameDiagnostics``.

        Args:
            batch: the :class:`UpdateBatch` returned by :meth:`update` for the image.
            tracked: number of tracks observed in the image.
            initialized: number of landmarks created at the image.

        Returns:
            :class:`FrameCounts`; ``updated`` counts applied updates (``r > 0``), ``mean_nis``
            and ``mean_r`` are over applied updates (0 and 1 when there are none).
        """
        applied = batch.r > 0.0
        n_applied = int(np.count_nonzero(applied))
        mean_nis, mean_r = 0.0, 1.0
        if n_applied:  # the mean of numpy (pairwise sum / count), without its overhead
            every = n_applied == applied.shape[0]
            nis = batch.nis if every else batch.nis[applied]
            r = batch.r if every else batch.r[applied]
            mean_nis = float(np.add.reduce(nis) / n_applied)
            mean_r = float(np.add.reduce(r) / n_applied)
        return FrameCounts(
            tracked=int(tracked),
            initialized=int(initialized),
            updated=n_applied,
            corrected=int(np.count_nonzero(batch.flags & FLAG_CORRECTED)),
            rejected=int(np.count_nonzero(batch.flags & FLAG_GATED)),
            diverged_total=self._diverged_total,
            mean_nis=mean_nis,
            mean_r=mean_r,
        )
